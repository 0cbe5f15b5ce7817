"""The paper's studies: the motion-correction ablation (Table I) and conventional 2D versus
robotic volumetry by simulated experts and non-experts (Table II).

- :mod:`~rsv_drake.studies.ablation`: ``run_ablation(AblationOptions)`` (``rsv ablation``).
- :mod:`~rsv_drake.studies.study`: ``run_study(StudyOptions)`` (``rsv study``).
- :mod:`~rsv_drake.studies.jobs`: per-scan jobs and their resumable result store.
- :mod:`~rsv_drake.studies.executors`: local process pool and Ray executors.
- :mod:`~rsv_drake.studies.operators`, :mod:`~rsv_drake.studies.conventional`: operator models
  and the 2D caliper measurement on synthesized frames.
- :mod:`~rsv_drake.studies.statistics`, :mod:`~rsv_drake.studies.report`.
"""

"""The paper's studies: the motion-correction ablation (Table I) and conventional 2D versus
robotic volumetry by simulated experts and non-experts (Table II).

- :mod:`~.ablation`: ``run_ablation(AblationOptions)`` (``rsv ablation``).
- :mod:`~.study`: ``run_study(StudyOptions)`` (``rsv study``).
- :mod:`~.jobs`: per-scan jobs and their resumable result store.
- :mod:`~.executors`: local process pool and Ray executors.
- :mod:`~.operators`, :mod:`~.conventional`: operator models
  and the 2D caliper measurement on synthesized frames.
- :mod:`~.statistics`, :mod:`~.report`.
"""

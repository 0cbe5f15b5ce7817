"""The paper's studies: the motion-correction ablation (Table I) and conventional 2D versus
robotic volumetry by simulated experts and non-experts (Table II).

- :mod:`~.ablation`: ``run_ablation(AblationOptions)`` (``rsv ablation``), ``report_ablation``
  (``--report-only``: the report from a store, scanning nothing), ``plan_ablation`` (``--plan``).
- :mod:`~.study`: ``run_study(StudyOptions)`` (``rsv study``), ``report_study``.
- :mod:`~.ablation_analysis`, :mod:`~.study_analysis`: each study's comparisons, effects, Holm
  family and findings (and the ablation's power plan).
- :mod:`~.jobs`: per-scan jobs and their resumable result store.
- :mod:`~.executors`: local process pool and Ray executors.
- :mod:`~.operators`, :mod:`~.conventional`: operator models
  and the 2D caliper measurement on synthesized frames.
- :mod:`~.statistics` (tests that check their assumptions, effect sizes with intervals, Holm,
  decisions), :mod:`~.power` (sample sizes), :mod:`~.report`.
"""

"""Online thyroid segmentation: QuickNAT, its training on synthesized sweeps, the Segmenter systems.

Modules (import them directly; this package imports nothing heavy, torch loads with them):
``quicknat`` (the network), ``losses`` (weighted cross-entropy + Dice), ``weights`` (safe weight
files with checksums), ``inference`` (``ThyroidSegmenter``: frame -> mask on the CPU), ``system``
(``Segmenter`` and ``OracleSegmenter`` LeafSystems), ``config`` / ``train`` (training loop over a
``FrameSource``), ``data`` (the synthesized-sweep source), ``evaluate``, ``toy``, ``bench``,
``sweep_segmentation`` (recorded PLUS sweeps segmented in the training geometry: ``rsv segment``),
``domain`` (is a frame like the training frames?), ``cli``.
"""

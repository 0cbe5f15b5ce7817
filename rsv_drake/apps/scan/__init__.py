"""The image-guided robotic scan: the diagram (``build_scan``), ``run(scenario) -> ScanResult``,
its files (``write_scan``), the hand-stepped scan of the notebooks and ``rsv scan``."""

"""The image-guided robotic scan: diagram, run, post-processing and the ``rsv scan`` command."""

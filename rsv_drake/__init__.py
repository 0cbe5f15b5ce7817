"""rsv_drake: robotic thyroid sonography and volumetry as one Drake systems diagram.

Import submodules directly (``rsv_drake.phantom``, ``rsv_drake.reconstruction``, ...); this package
imports nothing heavy (no torch, no pydrake) so that ``rsv --help`` stays fast.
"""

__version__ = "0.1.0"

"""B-mode ultrasound synthesis: probe geometry, tissue acoustics and image-formation numerics.

Everything here is plain numpy / OpenCV / numba on arrays and knows nothing about Drake; the
station's ``UltrasoundImageSynthesizer`` LeafSystem is a thin wrapper around
:func:`rsv_drake.imaging.bmode.synthesize_frame`.
"""

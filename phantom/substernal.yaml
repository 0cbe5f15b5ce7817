# A lobe reaching below the clavicle line: the right lobe is longer and sits lower, so its lower
# pole passes under a bone bar (clavicles and manubrium) across the front of the neck, where a
# probe on the skin cannot image it (the paper's "lobes partly below the clavicle").
base: cirs074
name: substernal
description: CIRS 074-like neck with a clavicle line and a right lobe reaching below it.
clavicle:
  x_mm: 42              # the clavicle line, caudal of the gland
  centre_depth_mm: 9.5  # bar centre below the local skin
  radius_x_mm: 7
  radius_depth_mm: 3.5
  half_width_mm: 58
thyroid:
  isthmus:
    x_mm: 8
    span_deg: auto   # chosen so the band ends inside both lobes (see thyroid.py)
  lobes:
    right:
      x_mm: 8
      length_mm: 76

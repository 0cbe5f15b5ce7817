# An asymmetric pair: the left lobe is the cirs074 lobe scaled by 1.5^(1/3) in every dimension,
# so its own volume is 1.5 times the right lobe's (the isthmus, split at the mid-plane, adds the
# same to both sides). The vessels on the left move out of the bigger lobe's way.
base: cirs074
name: asymmetric
description: CIRS 074-like neck with a left lobe 1.5 times the volume of the right one.
carotids:
  left: {y_mm: 35, centre_depth_mm: 43}
jugulars:
  left: {y_mm: 46, centre_depth_mm: 37}
thyroid:
  lobes:
    left:
      scale: 1.16

# A small normal adult thyroid (about 12 ml, the typical female volume in
# ../shared/facts/clinical.md): lobes 4.6 x 1.7 x 1.5 cm, a thin isthmus, no nodules.
# Everything not listed here comes from cirs074.yaml.
base: cirs074
name: normal_small
description: Small normal thyroid (about 12 ml) in the CIRS 074-like neck, no nodules.
thyroid:
  nodules: false
  isthmus:
    x_mm: 4
    height_mm: 12
    thickness_mm: 2.5
    span_deg: 68
  lobes:
    right: &small_lobe
      x_mm: 0
      y_mm: -18
      centre_depth_mm: 23
      length_mm: 46
      width_mm: 18
      depth_mm: 15
      taper: 0.7
      caudal_bulk: 0.3
      tilt_deg: 28
      pole_shift_depth_mm: 2
    left:
      <<: *small_lobe
      y_mm: 18

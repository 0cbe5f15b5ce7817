# A diffuse goitre (about 60 ml; goitres reach 60-100+ ml, ../shared/facts/clinical.md) in a
# larger neck: long, thick lobes that push the vessels laterally, a thick isthmus, nodules kept.
base: cirs074
name: goitre
description: Diffuse goitre (about 60 ml) in a 13 x 11 cm neck, with nodules.
neck:
  semi_axis_y_mm: 65
  semi_axis_z_mm: 55
  length_mm: 170
strap_muscles:
  half_width_mm: 40
sternocleidomastoids:
  y_min_mm: 38
  y_max_mm: 62
carotids:
  y_mm: 40
  centre_depth_mm: 46
jugulars:
  y_mm: 52
  centre_depth_mm: 40
vertebra:
  centre_depth_mm: 80
thyroid:
  isthmus:
    x_mm: 6
    height_mm: 22
    thickness_mm: 8.0
    span_deg: 76
  lobes:
    right: &goitre_lobe
      x_mm: 0
      y_mm: -24
      centre_depth_mm: 27
      length_mm: 76
      width_mm: 32
      depth_mm: 26
      taper: 0.65
      caudal_bulk: 0.35
      tilt_deg: 30
      pole_shift_depth_mm: 4
      nodules:
        - {tissue: cyst, offset_mm: [-12, -1, 1], radii_mm: [5, 5, 5]}
        - {tissue: lesion, offset_mm: [12, 1, -1], radii_mm: [6, 5, 5]}
    left:
      <<: *goitre_lobe
      y_mm: 24
      nodules:
        - {tissue: cyst, offset_mm: [10, 1, 0], radii_mm: [4.5, 4.5, 4.5]}
        - {tissue: lesion, offset_mm: [-12, -1, 1], radii_mm: [6, 5, 5]}

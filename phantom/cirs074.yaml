# CIRS 074-like anthropomorphic neck (thyroid ultrasound training phantom) as in the RSV paper.
#
# Format rsv-phantom/1 (rsv_drake/phantom/definition.py). Millimetres and degrees. Phantom frame N:
# x caudal along the neck axis, y toward the patient's left, z anterior; origin at the centre of
# the neck's ellipse at mid-length. Internal structures are placed by `centre_depth_mm`, the depth
# below the plane of the anterior skin apex; lateral positions are y (left +, right -).
# Dimensions: ../shared/facts/clinical.md (a slightly enlarged gland; the paper's CT ground truth
# is 30.01 ml).
format: rsv-phantom/1
name: cirs074
description: >-
  Anthropomorphic neck like the CIRS 074 thyroid phantom: slightly enlarged gland (two lobes and
  an isthmus), trachea, common carotids, internal jugular veins, one cyst and one isoechoic
  lesion per lobe.

neck:                        # outer elliptic cylinder (rsv_drake.phantom.neck.NeckGeometry)
  semi_axis_y_mm: 60         # 12 cm wide
  semi_axis_z_mm: 50         # 10 cm deep
  length_mm: 160

acoustics:                   # over rsv_drake/imaging/tissue.py's tissue defaults
  all_tissues:               # Zerdine tissue-mimicking gel: 1540 m/s throughout (CIRS)
    speed_of_sound_m_s: 1540

layers:                      # follow the skin all around the neck
  skin_mm: 2.0
  fat_mm: 3.5

strap_muscles:               # infrahyoid muscles over the gland, under the fat
  thickness_mm: 4.0
  half_width_mm: 34
  midline_gap_mm: 4

sternocleidomastoids:        # anterolateral bands over the carotid sheath
  thickness_mm: 9.0
  y_min_mm: 30
  y_max_mm: 56

trachea:                     # air lumen inside a cartilage wall
  centre_depth_mm: 27
  lumen_radius_mm: 8.0
  wall_mm: 2.0

carotids:                    # common carotid lumen, postero-lateral to each lobe (mirrored)
  y_mm: 33
  centre_depth_mm: 40
  radius_mm: 3.5

jugulars:                    # internal jugular vein lumen, lateral to the carotid (mirrored)
  y_mm: 44
  centre_depth_mm: 35
  radius_mm: 5.0

vertebra:                    # cervical vertebral body behind the trachea
  centre_depth_mm: 70
  radius_mm: 14

clavicle: null               # the CIRS block has no clavicle (see substernal.yaml)

thyroid:
  scale: 1.0                 # overall linear scale of the gland
  nodules: true              # cysts and lesions on or off
  trachea_gap_mm: 1.0        # gland keeps this gap to the trachea's outer wall
  isthmus:                   # arc band over the trachea joining the lobes
    x_mm: 5
    height_mm: 15
    thickness_mm: 4.0
    span_deg: 72             # half angle from anterior; `auto` fits it to the lobes
  lobes:
    right:                   # patient right = -y
      x_mm: 0
      y_mm: -21
      centre_depth_mm: 24
      length_mm: 62
      width_mm: 26
      depth_mm: 20
      taper: 0.7             # 0.5 round poles; larger = tapered poles
      caudal_bulk: 0.35      # bulkier lower pole
      tilt_deg: 30           # width axis turned from lateral toward posterior
      pole_shift_depth_mm: 3 # poles lie deeper: the lobe bows around the trachea
      nodules:
        - {tissue: cyst, offset_mm: [-10, -1, 1], radii_mm: [4, 4, 4]}
        - {tissue: lesion, offset_mm: [9, 1, -1], radii_mm: [4.5, 4, 4]}
    left:
      x_mm: 0
      y_mm: 21
      centre_depth_mm: 24
      length_mm: 62
      width_mm: 26
      depth_mm: 20
      taper: 0.7
      caudal_bulk: 0.35
      tilt_deg: 30
      pole_shift_depth_mm: 3
      nodules:
        - {tissue: cyst, offset_mm: [8, 1, 0], radii_mm: [3.5, 3.5, 3.5]}
        - {tissue: lesion, offset_mm: [-9, -1, 1], radii_mm: [4.5, 4, 4]}

extras: []

contact:                     # compliant hydroelastic neck for the station
  hydroelastic_modulus_pa: 2.0e5           # about 4 mm indentation at 5 N on this neck
  hunt_crossley_dissipation_s_per_m: 5.0
  mu_static: 0.2                           # gel-lubricated skin
  mu_dynamic: 0.2

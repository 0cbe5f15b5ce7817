# Named scenarios. Every entry starts from Defaults (YAML merge key) and overrides a few fields.
# Load one with rsv_drake.scenario.load_scenario(scenario_name="...") or `--scenario-name NAME`;
# every field is documented where its dataclass is (rsv_drake/scenario.py names them).
Defaults: &defaults
  plant_config:
    # The robot's 5 ms control period. Forces of the contact experiments (hold, 20 degree tilt,
    # 50 mm slide) are the same as at 1 and 2 ms to 0.01 N rms (benchmarks/bench_station.py).
    time_step: 0.005
    discrete_contact_approximation: sap
    contact_model: hydroelastic_with_fallback
  robot: !SimIiwa
    driver:
      control_mode: torque_only
      ext_joint_filter_tau: 0.01
  phantom: cirs074            # neck geometry and contact properties come from its definition
  ultrasound: null            # no imaging: pure-contact runs
  controller:
    force_setpoint_n: 5.0

Default:
  <<: *defaults

# The same run with a plant step of 1 ms.
FineStep:
  <<: *defaults
  plant_config:
    time_step: 0.001
    discrete_contact_approximation: sap
    contact_model: hydroelastic_with_fallback

# The controller and the robot's load data believe the probe is 10 % heavier than it is.
ProbeMassError:
  <<: *defaults
  probe_model_mass_scale: 1.1

# Placement over the left lobe.
LeftLobe:
  <<: *defaults
  placement:
    lobe: left

# As ProbeMassError, and torque_external is estimated from the same wrong load data, as a real
# iiwa reports it: the force estimate is then biased by the probe's missing weight.
ProbeMassErrorRobotEstimate:
  <<: *defaults
  probe_model_mass_scale: 1.1
  robot: !SimIiwa
    driver:
      control_mode: torque_only
      ext_joint_filter_tau: 0.01
    model_error_in_torque_external: true

# The simulated scanner on: 30 Hz B-mode frames from the true pose and the contact surface.
Imaging:
  <<: *defaults
  ultrasound:                 # SimUltrasound (untagged while it is the only scanner kind)
    rate_hz: 30.0

# The scan with the oracle segmenter (simulation only: it reads the ground-truth labels).
OracleScan:
  <<: *defaults
  ultrasound: {}
  segmenter: !Oracle {}

# One of everything (after Drake's hardware_sim): the LCM iiwa on an in-process queue (answered
# by rsv robot-sim in the same process: rsv_drake.apps.lockstep), frames from a recorded video
# file, QuickNAT, every correction rule with every option of ours, the safety supervisor, the
# recorder, the compounder (B-mode too), a dose and the live scan served over OpenIGTLink (on
# any free port of 127.0.0.1). The tests write the video and point ultrasound.source at it; for
# your own recording give its path and calibration.
OneOfEverything:
  <<: *defaults
  robot: !LcmIiwa
    driver:
      control_mode: torque_only
      ext_joint_filter_tau: 0.01
    lcm_url: "memq://one_of_everything"
    status_timeout_s: 2.0
  ultrasound: !FrameGrabber
    source: "sweep.avi"
    crop: [0, 0, 254, 450]
    pixel_spacing_mm: [0.1496063, 0.1]
    latency_s: 0.02
  segmenter: !QuickNat
    threads: 1
  corrections:
  - !ShadowPrevention {}
  - !LobeCentering
    largest_body: true
    min_response: 0.5
  safety: {}
  recorder:
    sync_period_s: 0.5
  compounder:
    bmode: true
  dose:
    dose_gy: 150.0
    uptake_percent: 50.0
    teff_days: 5.5
  igtl:
    port: 0

"""Applications: the runs users start, each built from the components' ``Add...`` functions.

- :mod:`~rsv_drake.apps.scan`: the image-guided robotic scan (``rsv scan``, ``rsv demo``).
- :mod:`~rsv_drake.apps.contact_experiment`: place, settle, tilt or slide (``rsv simulate``).
- :mod:`~rsv_drake.apps.contact_imaging`: frames through the real contact (``rsv image --contact``).
- :mod:`~rsv_drake.apps.robot_sim`: the robot and scanner as an LCM process (``rsv robot-sim``).
- :mod:`~rsv_drake.apps.hardware_contact`: the supervised contact loop on the hardware station
  (``rsv hardware-contact``); :mod:`~rsv_drake.apps.lockstep` runs it against robot-sim in one
  process; :mod:`~rsv_drake.apps.two_process` runs both as processes in a network namespace.
- :mod:`~rsv_drake.apps.studies`: the paper's studies (``rsv ablation``, ``rsv study``).
"""

"""Hardware side of the station: LCM buses, image transport and the ``rsv robot-sim`` process."""

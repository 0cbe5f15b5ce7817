"""The hardware side of the station: LCM buses, ultrasound frames over LCM (``!LcmImages``) and
real-time pacing that slips after a stall."""

"""The hardware side of the station: LCM buses, ultrasound frames over LCM (``!LcmImages``),
frames and tracked poses from a PlusServer over OpenIGTLink (``!IgtlImages``), the live scan
served over OpenIGTLink to 3D Slicer (``IgtlPublisher``) and real-time pacing that slips after
a stall."""

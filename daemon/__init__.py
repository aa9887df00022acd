"""uscal daemon: the calibration service for robot-assisted ultrasound puncture."""

__version__ = "0.1.0"

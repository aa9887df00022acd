"""Capture backends: depth cameras (RealSense, OAK, sim) and US frame grabbers (UVC, sim)."""

"""Needle segmentation and tip finding for the US image."""

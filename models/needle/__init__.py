"""Needle tip detectors: the classical baseline (and, later, the quantised U-Net)."""

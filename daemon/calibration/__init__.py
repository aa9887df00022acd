"""Calibration solver: T_probe_from_image from needle-tip pairs, with quality figures."""

from uscal.daemon.calibration.errors import SolveInputError
from uscal.daemon.calibration.solve import MODELS, Calibration, solve

__all__ = ["MODELS", "Calibration", "SolveInputError", "solve"]

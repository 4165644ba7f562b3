"""Baselines the paper compares ContrastiveTD3 against."""

from sb3_pixgoal.baselines.inverse_model import InverseModel

__all__ = ["InverseModel"]

"""Calibration of Gaussian predictions N(y_pred, y_std²) against targets y_true (the library's
``posemble::calibration``, CPU, float64): uncertainty-toolbox's metrics with the paper's UCS, and reliability
diagrams."""

from ._posemble import calibration_metrics as metrics
from ._posemble import calibration_reliability as reliability

__all__ = ["metrics", "reliability"]

"""posemble: 6D object pose estimation with calibrated deep-ensemble uncertainty, from Python.

The native module (``posemble._posemble``, Rust via PyO3) does the work; this package re-exports it:

- :class:`Engine` runs an ensemble (trained SurfEmb members, or the SIMULATED stand-in) on RGB(-D) images;
- :func:`estimate_from_outputs` runs the same estimator and ensemble statistics on network outputs you made
  yourself (e.g. a SurfEmb model in PyTorch);
- :func:`bop_eval` and :func:`pose_error` are bop_toolkit's BOP19 evaluation and pose errors;
- :mod:`posemble.calibration` has the uncertainty-calibration metrics and reliability diagrams;
- :func:`synth`, :func:`synth_dataset` and :func:`render` make synthetic scenes and renders.

Conventions: x_cam = R·x_model + t, lengths in mm, K and R row-major, pixel (u, v)'s centre at (u, v).
Errors: ``ValueError`` for bad arguments or file contents, ``OSError`` for unreadable files, :class:`GpuError`
for the GPU; messages name the argument, file and field.
"""

from . import calibration
from ._posemble import (
    Engine,
    GpuError,
    __version__,
    adapter,
    bop_eval,
    estimate_from_outputs,
    pose_error,
    render,
    synth,
    synth_dataset,
)

__all__ = [
    "Engine",
    "GpuError",
    "__version__",
    "adapter",
    "bop_eval",
    "calibration",
    "estimate_from_outputs",
    "pose_error",
    "render",
    "synth",
    "synth_dataset",
]

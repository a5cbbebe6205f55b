"""vgjax: videogrammetric modal identification in JAX.

Importing vgjax turns on JAX's 64-bit mode (``jax_enable_x64``): damping ratios of
0.03 % do not survive float32. Set it yourself before importing JAX code of your own
if you want it explicit: ``jax.config.update("jax_enable_x64", True)``.
"""

import jax as _jax

_jax.config.update("jax_enable_x64", True)

from vgjax.errors import (  # noqa: E402
    ConvergenceWarning, FileFormatError, GeometryWarning, IllConditionedWarning, InputError, ModelWarning, ResolutionWarning,
    VgjaxError, VgjaxWarning)
from vgjax.camera import Camera, load_cameras, save_cameras  # noqa: E402

__version__ = "0.1.0"
from vgjax.triangulation import triangulate, triangulation_angle  # noqa: E402
from vgjax.eigensystem import Modes, era, mac, pair_modes, ssi_cov  # noqa: E402
from vgjax.stabilization_diagram import Stabilization, identify, stabilization  # noqa: E402
from vgjax.next import next_correlations  # noqa: E402
from vgjax.excitation import classify_excitation  # noqa: E402
from vgjax.pipeline import two_stage  # noqa: E402
from vgjax import calibrate, fullfield, io, plot, simulate, tracking  # noqa: E402
from vgjax import model  # noqa: E402, F401 (the motion model's old home, kept as vgjax.model for existing code)
from vgjax.joint import (Fit, Prior, block_bootstrap, crlb, crlb_signals, outlier_report, refine,  # noqa: E402
                         refine_batch, refine_signals, residuals)
from vgjax.results import Results  # noqa: E402
from vgjax import project  # noqa: E402

__all__ = [
    "Camera", "load_cameras", "save_cameras",
    "triangulate", "triangulation_angle",
    "Modes", "era", "ssi_cov", "mac", "pair_modes", "Stabilization", "stabilization", "identify", "next_correlations",
    "classify_excitation",
    "two_stage", "Prior", "Fit", "refine", "refine_batch", "crlb", "refine_signals", "crlb_signals", "residuals",
    "block_bootstrap",
    "outlier_report",
    "Results",
    "calibrate", "io", "tracking", "fullfield", "simulate", "plot", "project", "VgjaxError", "InputError", "FileFormatError",
    "VgjaxWarning", "ConvergenceWarning", "IllConditionedWarning", "GeometryWarning", "ModelWarning", "ResolutionWarning",
]

#: Modules moved into :mod:`vgjax.tracking`; the old names work for one release (with a DeprecationWarning).
_MOVED = ("track", "subsets", "detect", "detect_kornia")


def __getattr__(name):
    if name in _MOVED:
        import importlib

        return importlib.import_module(f"vgjax.{name}")
    raise AttributeError(f"module 'vgjax' has no attribute {name!r}")

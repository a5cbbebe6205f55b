"""The joint fit: the modal motion model fitted directly to the observations.

The parts are the estimator's parts:

- :mod:`vgjax.joint.motion`: modal superposition of damped exponentials plus polynomial
  drift (also what :mod:`vgjax.simulate` moves targets with), and the parameter pytree.
- :mod:`vgjax.joint.observe`: observation models (several calibrated cameras; signals,
  which also cover one camera's image plane), each an ``eqx.Module``.
- :mod:`vgjax.joint.schur`: the Schur-eliminated Levenberg–Marquardt descent for
  optimistix, generic over any model whose residual blocks depend on one local block plus
  the globals.
- :mod:`vgjax.joint.stats`: covariance (model-based and robust), Cramér–Rao bound, health checks.
- :mod:`vgjax.joint.diagnostics`: residual whiteness, normality, spectral structure.
- :mod:`vgjax.joint.ambient`: the stochastic modal model of ambient records, fitted band by
  band in the frequency domain (signals and stereo pixels).
- :mod:`vgjax.joint.bootstrap`: the moving-block bootstrap that checks the robust errors.
- :mod:`vgjax.joint.fit`: :class:`Fit` and :class:`Layout`.
- :mod:`vgjax.joint.solve`: the compiled solve and its statistics, shared by every model.
- :mod:`vgjax.joint.api`: the camera entry points :func:`refine`, :func:`refine_batch`,
  :func:`crlb`, :func:`residuals`, :func:`outlier_report`, and :func:`joint_problem` (the
  least-squares problem itself, for another solver).
- :mod:`vgjax.joint.signals`: :func:`refine_signals` and :func:`crlb_signals`.

A fourth observation model is one subclass of :class:`vgjax.joint.observe.Observation`.
"""

from vgjax.joint.api import crlb, joint_problem, outlier_report, refine, refine_batch, residuals
from vgjax.joint.fit import Fit, Layout
from vgjax.joint.signals import crlb_signals, refine_signals
from vgjax.joint.bootstrap import block_bootstrap
from vgjax.joint.diagnostics import Diagnostics
from vgjax.joint.motion import Params
from vgjax.joint.observe import Cameras, Observation, Prior, Signals
from vgjax.joint.schur import SchurDescent
from vgjax.joint.stats import ILL_CONDITIONED, MISFIT_RATIO, UNEXPLAINED_PEAK_RATIO, unexplained_peaks

__all__ = ["Prior", "Fit", "Layout", "Params", "refine", "refine_batch", "crlb", "refine_signals", "crlb_signals",
           "residuals", "outlier_report", "unexplained_peaks", "Observation", "Cameras", "Signals", "SchurDescent",
           "ILL_CONDITIONED", "MISFIT_RATIO", "UNEXPLAINED_PEAK_RATIO", "block_bootstrap", "Diagnostics",
           "joint_problem"]

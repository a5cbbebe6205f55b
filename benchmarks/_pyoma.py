"""pyOMA2 peer for benchmarks/uncertainty.py (the ambient estimator against SSI-cov with uncertainty).

One public function, :func:`pyoma2_ssicov`, runs pyOMA2 (pip ``pyoma-2`` 1.4.3, import
``pyoma2``) covariance-driven SSI with its first-order (Döhler & Mevel 2013) uncertainty
propagation, and extracts the modes near given reference frequencies the way an expert
reads a stabilisation diagram.

pyOMA2 API used (1.4.3; the ``SSIcov`` class of older releases is now ``SSI(method="cov")``):

    from pyoma2.setup import SingleSetup
    from pyoma2.algorithms import SSI
    ss = SingleSetup(y, fs)                 # y: (T, m) array
    ss.detrend_data(); ss.decimate_data(q)  # optional preprocessing (scipy detrend/decimate)
    alg = SSI(name="ssicov", method="cov", br=..., ordmin=0, ordmax=..., step=1,
              calc_unc=True, nb=..., sc={...}, hc={...})
    ss.add_algorithms(alg); ss.run_by_name("ssicov")
    r = alg.result   # Fn_poles, Xi_poles, Fn_poles_std, Xi_poles_std, Lab: (ordmax, ordmax/step+1)
    alg.mpe(sel_freq=[...], order_in=40)    # pyOMA2's own pick -> r.Fn, r.Xi, r.Fn_std, r.Xi_std

Units (read in pyoma2/functions/ssi.py::SSI_poles): Fn in Hz (|lambda_c|/2pi, i.e. the undamped
natural frequency), Xi is a damping RATIO (-Re(lambda_c)/|lambda_c|, not %), Fn_poles_std in Hz,
Xi_poles_std in ratio (square roots of the diagonal of the propagated covariance; the result-class
docstrings call them "covariance", but they are standard deviations).

The selection of one pole per mode is done here from pyOMA2's pole arrays, with the same
nearest-pole logic as ``SSI.mpe``, because ``mpe`` silently drops modes it cannot match
(so its outputs become shorter and misaligned with ``sel_freq``) and its ``order_in="find_min"``
uses ``rtol`` as an ABSOLUTE window in Hz and needs exactly one stable pole per window at one
order. No pyOMA2 code is changed.

Independent of vgjax; deterministic (no random numbers are used).
"""

from __future__ import annotations

import contextlib
import io
import math
import os
import time
import warnings

os.environ.setdefault("MPLBACKEND", "Agg")  # pyOMA2 may import matplotlib; never open a GUI

import numpy as np

__all__ = ["pyoma2_ssicov", "default_settings"]

# Stabilisation (soft) criteria between consecutive orders: 1 % in frequency, 5 % in damping
# (relative), MAC >= 0.98.  The usual expert values (pyOMA2's defaults, 5 %/10 %/5 %, are loose).
DEFAULT_SC = {"err_fn": 0.01, "err_xi": 0.05, "err_phi": 0.02}
# Hard criteria: pyOMA2 defaults (0 < xi < 0.2, MPC >= 0.5, MPD <= 0.5, CoV_f = std/f < 0.2).
DEFAULT_HC = {"xi_max": 0.2, "mpc_lim": 0.5, "mpd_lim": 0.5, "CoV_max": 0.2}


def default_settings(fs, reference_hz, n_channels, n_samples):
    """Expert defaults used when the caller gives none (see the module report for reasons).

    * block rows ``br``: br/fs >= 1 period of the slowest mode, and at least 50 (pyOMA2's docs
      use br=50 on real records); capped so that each of the ``nb`` uncertainty blocks still
      holds >= 2*br samples (the lags spanned by one Hankel column).
    * ``ordmax``: max(40, 8 x number of modes) (docs: 50; KOMA's notebook: 60 for 5 modes;
      the cost of pyOMA2's uncertainty propagation grows fast with it), capped at br*m.
    * ``nb`` = 50 (pyOMA2's default number of blocks for cov(H)).
    """
    ref = np.atleast_1d(np.asarray(reference_hz, dtype=float))
    fmin = float(np.nanmin(ref))
    nb = 50
    br = max(int(math.ceil(fs / fmin)), 50)
    br = min(br, max(int(n_samples // nb // 2), 2))
    ordmax = max(40, 8 * len(ref))
    ordmax = int(min(ordmax, br * n_channels))
    return {"br": br, "ordmax": ordmax, "nb": nb}


def _windows(ref, rtol):
    """Frequency window of each reference mode: within rtol*f of it and closer to it than to
    any other reference (so close modes cannot grab each other's poles)."""
    order = np.argsort(ref)
    lo = np.empty_like(ref)
    hi = np.empty_like(ref)
    s = ref[order]
    mids = 0.5 * (s[1:] + s[:-1])
    lo_s = np.concatenate([[-np.inf], mids])
    hi_s = np.concatenate([mids, [np.inf]])
    lo[order] = lo_s
    hi[order] = hi_s
    lo = np.maximum(lo, ref * (1 - rtol))
    hi = np.minimum(hi, ref * (1 + rtol))
    return lo, hi


def _select(res, ref, rtol, step, selection, order, min_order, min_stable):
    """Pick one pole per reference mode from pyOMA2's pole arrays.

    selection="median" (default): among the *stable* poles (Lab == 1: passed pyOMA2's hard
    criteria and the soft criteria w.r.t. the previous order) of every order >= min_order
    inside the mode's window, take the pole whose frequency is the median of that column of
    the stabilisation diagram (lower median for an even count, ties -> lowest order).  This is
    what an expert does by eye -- pick a pole in the middle of the stable column -- made
    deterministic.  It needs >= min_stable stable poles, else NaN.
    selection="order": the pole nearest the reference at the fixed model order ``order``
    (like ``SSI.mpe(order_in=order)``); NaN if it is outside the window.
    """
    Fn, Xi, Lab = res.Fn_poles, res.Xi_poles, res.Lab
    Fs, Xs = res.Fn_poles_std, res.Xi_poles_std
    n = len(ref)
    out = {k: np.full(n, np.nan) for k in ("frequency", "damping", "frequency_std", "damping_std")}
    out["order"] = np.full(n, -1, dtype=int)
    out["n_stable"] = np.zeros(n, dtype=int)
    lo, hi = _windows(ref, rtol)
    ncol = Fn.shape[1]
    orders = np.arange(ncol) * step
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(Fn) & np.isfinite(Xi) & np.isfinite(Fs) & np.isfinite(Xs)
        stable = valid & (Lab == 1) & (orders[None, :] >= min_order)
    for j in range(n):
        with np.errstate(invalid="ignore"):
            inwin = (Fn >= lo[j]) & (Fn <= hi[j])
        if selection == "median":
            m = stable & inwin
            out["n_stable"][j] = int(m.sum())
            if m.sum() < max(int(min_stable), 1):
                continue
            rows, cols = np.nonzero(m)
            f = Fn[rows, cols]
            srt = np.lexsort((cols, f))  # by frequency, then by order
            k = srt[(len(f) - 1) // 2]
            r_, c_ = rows[k], cols[k]
        elif selection == "order":
            c_ = int(order // step)
            col = np.where(valid[:, c_] & inwin[:, c_], Fn[:, c_], np.nan)
            out["n_stable"][j] = int((stable[:, c_] & inwin[:, c_]).sum())
            if not np.isfinite(col).any():
                continue
            r_ = int(np.nanargmin(np.abs(col - ref[j])))
        else:
            raise ValueError(f"unknown selection {selection!r}")
        out["frequency"][j] = Fn[r_, c_]
        out["damping"][j] = Xi[r_, c_]
        out["frequency_std"][j] = Fs[r_, c_]
        out["damping_std"][j] = Xs[r_, c_]
        out["order"][j] = int(orders[c_])
    return out


def pyoma2_ssicov(
    y,
    fs,
    reference_hz,
    *,
    block_rows=None,
    max_order=None,
    n_blocks=None,
    decimate=1,
    detrend=True,
    selection="median",
    order=None,
    min_order=None,
    min_stable=5,
    rtol=0.05,
    sc=None,
    hc=None,
    quiet=True,
    return_algorithm=False,
):
    """Run pyOMA2's SSI-cov with calc_unc=True on y (T, m) sampled at fs Hz.

    reference_hz: approximate frequencies (Hz) of the modes to extract (the expert's selection,
    e.g. from a stabilization diagram or the true values).

    Returns dict with numpy arrays (len(reference_hz),): 'frequency' (Hz), 'damping' (ratio,
    not %), 'frequency_std' (Hz), 'damping_std' (ratio) -- NaN where a mode was not found --
    plus 'order' (model order of the chosen pole, -1 if none) and 'n_stable' (stable poles in
    the mode's window), and 'settings' (dict of what was used) and 'seconds' (wall time of the
    run: setup + pyOMA2 SSI with uncertainty + selection).

    Keyword options
    ---------------
    block_rows, max_order, n_blocks : SSI ``br``, ``ordmax`` and ``nb`` (blocks used to estimate
        cov(H)); None -> :func:`default_settings`.
    decimate : int, pyOMA2 ``SingleSetup.decimate_data(q)`` factor (1 = none).
    detrend : bool, pyOMA2 ``SingleSetup.detrend_data()`` (linear) before the run.
    selection : "median" (default; stable-column median, see ``_select``) or "order"
        (nearest pole at the fixed model order ``order``, like ``SSI.mpe(order_in=order)``).
    min_order : lowest order considered by "median" (default: 2 x number of modes, the
        smallest order that can hold all the modes).
    min_stable : "median" needs at least this many stable poles in a window.
    rtol : relative half-width of the window around each reference frequency.
    sc, hc : pyOMA2 soft / hard validation criteria dicts (defaults DEFAULT_SC / DEFAULT_HC).
    quiet : silence pyOMA2's tqdm progress bars and log messages.
    return_algorithm : also return the pyOMA2 ``SSI`` object under key 'algorithm'.
    """
    t0 = time.perf_counter()
    from pyoma2.algorithms import SSI
    from pyoma2.setup import SingleSetup

    y = np.asarray(y, dtype=float)
    if y.ndim != 2:
        raise ValueError("y must be (T, m)")
    if y.shape[0] < y.shape[1]:
        warnings.warn("y has fewer rows than columns; expected (T, m) with time along axis 0")
    ref = np.atleast_1d(np.asarray(reference_hz, dtype=float))
    q = int(decimate)
    fs_run = fs / q if q > 1 else float(fs)
    n_run = y.shape[0] // q if q > 1 else y.shape[0]

    d = default_settings(fs_run, ref, y.shape[1], n_run)
    br = int(block_rows) if block_rows is not None else d["br"]
    nb = int(n_blocks) if n_blocks is not None else d["nb"]
    ordmax = int(max_order) if max_order is not None else int(min(d["ordmax"], br * y.shape[1]))
    if min_order is None:
        min_order = 2 * len(ref)
    sc = dict(DEFAULT_SC if sc is None else sc)
    hc = dict(DEFAULT_HC if hc is None else hc)
    step = 1  # pyOMA2's uncertainty propagation is only correct for step=1 (see report)
    if selection == "order":
        if order is None:
            raise ValueError('selection="order" needs order=')
        order = int(order)
        if not 0 < order <= ordmax:
            raise ValueError("order must be in 1..max_order")

    settings = {
        "pyoma2_version": _pyoma2_version(),
        "method": "cov",
        "br": br,
        "ordmin": 0,
        "ordmax": ordmax,
        "step": step,
        "calc_unc": True,
        "nb": nb,
        "sc": sc,
        "hc": hc,
        "fs_input": float(fs),
        "decimate": q,
        "fs_used": fs_run,
        "detrend": bool(detrend),
        "selection": selection,
        "order": order,
        "min_order": int(min_order),
        "min_stable": int(min_stable),
        "rtol": float(rtol),
        "n_samples_used": int(n_run),
        "block_seconds": br / fs_run,
        "samples_per_unc_block": int((n_run - 2 * br + 1) // nb),
    }

    sink = io.StringIO()
    ctx = contextlib.redirect_stderr(sink) if quiet else contextlib.nullcontext()
    import logging

    lg = logging.getLogger("pyoma2")
    old_level = lg.level
    if quiet:
        lg.setLevel(logging.ERROR)
    try:
        with ctx, warnings.catch_warnings():
            if quiet:
                warnings.simplefilter("ignore")
            ss = SingleSetup(y.copy(), fs=float(fs))
            if detrend:
                ss.detrend_data()
            if q > 1:
                ss.decimate_data(q=q)
            alg = SSI(
                name="ssicov",
                method="cov",
                br=br,
                ordmin=0,
                ordmax=ordmax,
                step=step,
                calc_unc=True,
                nb=nb,
                sc=sc,
                hc=hc,
            )
            ss.add_algorithms(alg)
            ss.run_by_name("ssicov")
            out = _select(alg.result, ref, rtol, step, selection, order, min_order, min_stable)
    finally:
        lg.setLevel(old_level)
    out["settings"] = settings
    out["seconds"] = time.perf_counter() - t0
    if return_algorithm:
        out["algorithm"] = alg
    return out


def _pyoma2_version():
    try:
        from importlib.metadata import version

        return version("pyoma-2")
    except Exception:  # pragma: no cover
        return "unknown"

"""Do the standard errors hold? Coverage of the 95 % intervals over independent records,
on data that break the free-decay model, on ambient records, against pyOMA2, and on real
repeats.

Cases (every record a new seed; vgjax with its defaults: ``identify`` then
``refine_signals`` / ``two_stage`` then ``refine``, ``excitation="auto"``; modes paired with
the truth by ``vgjax.pair_modes``):

- ``free_ar1``: free decays in coloured noise with drift (the first 25 records also by the
  moving-block bootstrap, :func:`vgjax.block_bootstrap`, the check on the robust errors). 3 channels, 1.3 / 2.9 Hz, damping
  1 / 1 %, amplitudes 0.12–0.64, 30 s at 50 Hz; AR(1) noise (coefficient 0.85, innovation
  0.03: std 0.057) plus a random quadratic drift per channel (coefficients N(0, 0.05)). Not
  the fitted model (white noise, no drift).
- ``free_nonlinear``: free decays with amplitude-dependent damping, ``zeta(a) = zeta_0 (1 +
  0.3 (a / a_0)^2)`` (``a`` the mode's amplitude, ``a_0`` its initial one), integrated by RK4
  at 20x the sampling rate; white noise. The "truth" is the pseudo-true value (the fit of
  the noise-free record: what the estimator converges to); the coverage of the
  small-amplitude ``zeta_0`` is given beside it.
- ``ambient_frame``: KOMA's 5-storey shear frame (k = 8000, m = 500, c = 50), displacements
  under white-noise forces at every storey, exact discretisation at 12 Hz, 1200 s,
  measurement noise 0.6 x each channel's std (as KOMA's example) — and pyOMA2's SSI-cov with
  its uncertainty (``calc_unc=True``) on the same records at good settings (block rows 50,
  orders to 60, modes picked at the truth's frequencies: an expert's selection, better than
  automatic).
- ``ambient_stereo``: the antenna's rim (18 targets, two cameras 1.5 m away), five modes
  (0.21–2.39 Hz, damping 1–2 %) driven by white noise, 300 s at 30 fps, 0.1 px noise;
  ``two_stage`` then ``refine`` on the pixels.

Real records (no truth): the Heritage Court Tower's two setups (ambient accelerations, 40
Hz): each setup's modes with intervals, and for every mode both find the difference in
combined standard errors ``(a - b) / sqrt(s_a^2 + s_b^2)``; KOMA's shipped record
(Newmark-integrated) against its exact reference and against the Newmark recurrence's own
poles (the samples' true modes: the average-acceleration method lengthens periods).

Coverage is given with its 90 % binomial interval (Wilson); "consistent with 95 %" where the
interval contains 0.95.

    python benchmarks/uncertainty.py [--records 100] [--cases free_ar1,...] [--quick]
"""

import argparse
import json
import time
import warnings
from pathlib import Path

import numpy as np
from _common import RESULTS, ar1_noise, nonlinear_decay, report

import vgjax
from vgjax import simulate
from vgjax.joint.motion import modal_response

DATA = Path(__file__).resolve().parents[1] / "tests" / "data"
CASES = ("free_ar1", "free_nonlinear", "ambient_frame", "ambient_stereo", "real")
#: Records of free_ar1 that are also bootstrapped (100 moving-block resamples each).
N_BOOTSTRAP_RECORDS = 25
Z95 = 1.959964


def wilson(k: int, n: int, z: float = 1.645):
    """90 % Wilson interval of a proportion ``k / n``."""
    if n == 0:
        return (np.nan, np.nan)
    p = k / n
    den = 1 + z**2 / n
    mid = (p + z**2 / (2 * n)) / den
    half = z * np.sqrt(p * (1 - p) / n + z**2 / (4 * n**2)) / den
    return (mid - half, mid + half)


def _plain(value):
    """NumPy → lists and floats (NaN → None) for the JSON file."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, (np.ndarray, np.generic)) or hasattr(value, "__array__"):
        arr = np.asarray(value)
        return _plain(arr.tolist()) if arr.ndim else _plain(arr.item())
    if isinstance(value, float) and not np.isfinite(value):
        return None
    return value


def _nan(value):
    """Inverse of :func:`_plain` for the rows (None → NaN)."""
    if isinstance(value, dict):
        return {k: _nan(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_nan(v) for v in value]
    return np.nan if value is None else value


def _modes(f, z, shapes):
    n = len(f)
    return vgjax.Modes(frequency=np.asarray(f, float), damping=np.asarray(z, float), shapes=np.asarray(shapes),
                       emac=np.ones(n), mpc=np.ones(n))


def _collect(fit, truth, extra=None):
    """Per true mode: estimate, reported (robust) and model-based std; NaN where unpaired."""
    idx = vgjax.pair_modes(fit.modes, truth, frequency_tol=0.05, min_mac=0.0)
    m = fit.modes.take(idx)
    get = lambda d, k: np.where(idx >= 0, np.asarray(d[k])[np.maximum(idx, 0)], np.nan)  # noqa: E731
    row = {"f": m.frequency, "z": m.damping, "f_std": m.frequency_std, "z_std": m.damping_std,
           "f_model": get(fit.model_std, "frequency"), "z_model": get(fit.model_std, "damping"),
           "f_robust": get(fit.robust_std, "frequency"), "z_robust": get(fit.robust_std, "damping"),
           "excitation": fit.layout.excitation,
           "not_white": int(fit.diagnostics.n_not_white) if fit.diagnostics is not None else -1}
    row.update(extra or {})
    return row


def _summary(rows, f_true, z_true, prefix=("f", "z"), kinds=("std", "model", "robust")):
    """Coverage, RMSE and mean std per mode from rows of :func:`_collect`."""
    out = []
    for r in range(len(f_true)):
        for key, truth in zip(prefix, (f_true, z_true)):
            est = np.array([row[key][r] for row in rows], float)
            t = np.full(len(rows), truth[r])
            ok = np.isfinite(est)
            entry = {"mode": r + 1, "parameter": "frequency" if key == "f" else "damping", "found": int(ok.sum()),
                     "records": len(rows), "rmse": float(np.sqrt(np.mean((est[ok] - t[ok]) ** 2))) if ok.any() else None,
                     "bias": float(np.mean(est[ok] - t[ok])) if ok.any() else None}
            for kind in kinds:
                std = np.array([row[f"{key}_{kind}"][r] for row in rows], float)
                good = ok & np.isfinite(std)
                hit = int(np.sum(np.abs(est[good] - t[good]) <= Z95 * std[good]))
                entry[kind] = {"coverage": hit / max(good.sum(), 1), "interval": wilson(hit, int(good.sum())),
                               "mean_std": float(np.mean(std[good])) if good.any() else None}
            out.append(entry)
    return out


# -- cases ---------------------------------------------------------------------------------
def free_ar1(n_records: int, n_bootstrap: int = N_BOOTSTRAP_RECORDS):
    fs, T = 50.0, 1500
    f, z = np.array([1.3, 2.9]), np.array([0.01, 0.01])
    rng0 = np.random.default_rng(0)
    psi = rng0.standard_normal((2, 3)) + 0.05j * rng0.standard_normal((2, 3))
    t = np.arange(T) / fs
    clean = np.asarray(modal_response(f, z, psi, t))
    truth = _modes(f, z, psi)
    rows = []
    for s in range(n_records):
        rng = np.random.default_rng(1000 + s)
        e = ar1_noise(rng, (T, 3), 0.85, 0.03)
        drift = rng.standard_normal((2, 3)) * 0.05
        y = clean + e + (t / t[-1])[:, None] * drift[0] + (t / t[-1])[:, None] ** 2 * drift[1]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            fit = vgjax.refine_signals(y, fs, vgjax.identify(y, fs))
        extra = {}
        if s < n_bootstrap and fit.layout.excitation == "free":  # the check on the robust errors
            idx = vgjax.pair_modes(fit.modes, truth, frequency_tol=0.05, min_mac=0.0)
            boot = vgjax.block_bootstrap(fit, y, fs, n_resamples=100, seed=s)
            for key, name in (("f", "frequency"), ("z", "damping")):
                extra[f"{key}_bootstrap"] = np.where(idx >= 0, boot[name][np.maximum(idx, 0)], np.nan)
        rows.append(_collect(fit, truth, extra))
    boot_rows = [r for r in rows if "f_bootstrap" in r]
    return {"rows": rows, "summary": _summary(rows, f, z), "truth": {"frequency": f.tolist(), "damping": z.tolist()},
            "bootstrap_summary": _summary(boot_rows, f, z, kinds=("std", "bootstrap")), "bootstrap_records": len(boot_rows)}


def free_nonlinear(n_records: int):
    fs, T = 50.0, 1500
    f, z0 = np.array([1.3, 2.9]), np.array([0.01, 0.02])
    phi = np.array([[1.0, 0.6, -0.4], [0.5, -1.0, 0.8]])
    q = nonlinear_decay(f, z0, np.array([1.0, 0.8]), 0.3, fs, T)
    clean = q @ phi
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        start = vgjax.identify(clean + 1e-6 * np.random.default_rng(0).standard_normal(clean.shape), fs)
        pseudo = vgjax.refine_signals(clean, fs, start, excitation="free")
    pf, pz = np.asarray(pseudo.modes.frequency), np.asarray(pseudo.modes.damping)
    order = np.argsort(pf)
    pf, pz = pf[order], pz[order]
    truth = _modes(pf, pz, phi + 0j)
    rows = []
    for s in range(n_records):
        y = clean + 0.05 * np.random.default_rng(2000 + s).standard_normal(clean.shape)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            fit = vgjax.refine_signals(y, fs, vgjax.identify(y, fs))
        rows.append(_collect(fit, truth))
    small = _summary(rows, f, z0, kinds=("std",))
    return {"rows": rows, "summary": _summary(rows, pf, pz), "summary_small_amplitude": small,
            "pseudo_true": {"frequency": pf.tolist(), "damping": pz.tolist()},
            "small_amplitude": {"frequency": f.tolist(), "damping": z0.tolist()}}


def ambient_frame(n_records: int, with_peer: bool = True, peer_records: int | None = None):
    structure = simulate.shear_frame()
    truth = structure.modes()
    f, z = np.asarray(truth.frequency), np.asarray(truth.damping)
    rows, peer_rows, times = [], [], {"vgjax": [], "pyoma2": []}
    peer = None
    if with_peer:
        try:
            from _pyoma import pyoma2_ssicov as peer
        except ImportError as exc:
            print(f"pyOMA2 not available ({exc}); vgjax only")
    for s in range(n_records):
        rec = simulate.ambient_response(structure, 12.0, 1200.0, seed=3000 + s)
        t0 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            fit = vgjax.refine_signals(rec.y, rec.fs, vgjax.identify(rec.y, rec.fs))
        times["vgjax"].append(time.perf_counter() - t0)
        rows.append(_collect(fit, truth))
        if peer is not None and s < (n_records if peer_records is None else peer_records):
            out = peer(rec.y, rec.fs, f)
            times["pyoma2"].append(out["seconds"])
            peer_rows.append({"f": out["frequency"], "z": out["damping"], "f_std": out["frequency_std"],
                              "z_std": out["damping_std"]})
        print(f"ambient_frame {s}: {times['vgjax'][-1]:.1f} s, excitation {fit.layout.excitation}", flush=True)
    result = {"rows": rows, "summary": _summary(rows, f, z), "truth": {"frequency": f.tolist(), "damping": z.tolist()},
              "seconds_median": {k: float(np.median(v)) if v else None for k, v in times.items()}}
    if peer_rows:
        result["pyoma2_rows"] = peer_rows
        result["pyoma2_summary"] = _summary(peer_rows, f, z, kinds=("std",))
        result["pyoma2_settings"] = out["settings"]
        result["same_records_vgjax_summary"] = _summary(rows[:len(peer_rows)], f, z)
    return result


def ambient_stereo(n_records: int):
    X0 = simulate.antenna_geometry(18)
    shapes = np.real(simulate.antenna_shapes(X0))
    f = np.array([0.21, 1.07, 1.26, 2.21, 2.39])
    z = np.array([0.02, 0.015, 0.01, 0.012, 0.01])
    truth = _modes(f, z, shapes + 0j)
    rows = []
    for s in range(n_records):
        ex = simulate.ambient_experiment(simulate.antenna_cameras(), X0, {"frequency": f, "damping": z,
                                                                          "shapes": shapes},
                                         30.0, 300.0, 0.1, rms_mm=np.array([3.0, 2.0, 2.0, 1.0, 1.0]), seed=4000 + s)
        t0 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            modes, _ = vgjax.two_stage(ex.cameras, ex.uv, ex.fs)
            fit = vgjax.refine(ex.cameras, ex.uv, ex.fs, modes)
        rows.append(_collect(fit, truth, {"seconds": time.perf_counter() - t0}))
        print(f"ambient_stereo {s}: {rows[-1]['seconds']:.1f} s, excitation {fit.layout.excitation}", flush=True)
    return {"rows": rows, "summary": _summary(rows, f, z), "truth": {"frequency": f.tolist(), "damping": z.tolist()}}


def _newmark_poles(structure, fs):
    """Modes of the average-acceleration Newmark recurrence (gamma 1/2, beta 1/4) of a
    structure with proportional damping: the true modes of its samples."""
    lam, V = np.linalg.eig(np.linalg.solve(structure.M, structure.K))
    h = 1.0 / fs
    out = []
    for w2 in np.sort(lam.real):
        c = structure.C[0, 0] / structure.M[0, 0]  # C = c M (KOMA's frame)
        # u_(k+1), v_(k+1), a_(k+1) from the modal SDOF u'' + c u' + w^2 u = 0 (free part)
        A1 = np.array([[1 + 0.25 * h**2 * w2, 0.25 * h**2 * c], [0.5 * h * w2, 1 + 0.5 * h * c]])
        A0 = np.array([[1 - 0.25 * h**2 * w2, h - 0.25 * h**2 * c], [-0.5 * h * w2, 1 - 0.5 * h * c]])
        z = np.linalg.eigvals(np.linalg.solve(A1, A0))
        z = z[np.argmax(z.imag)]
        s = np.log(z) * fs
        out.append((abs(s) / (2 * np.pi), -s.real / abs(s)))
    return np.array(out)


def real(peer=None):
    out = {}
    htc = {}
    for setup in (1, 2):
        y = np.loadtxt(DATA / "htc_heritage_court" / f"dherita{setup}.asc")
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            start, diagram = vgjax.identify(y, 40.0, frequency_range=(0.5, 5.0), return_diagram=True)
            fit = vgjax.refine_signals(y, 40.0, start, response="acceleration")
        htc[setup] = {"frequency": np.asarray(fit.modes.frequency).tolist(),
                      "damping": np.asarray(fit.modes.damping).tolist(),
                      "frequency_std": np.asarray(fit.modes.frequency_std).tolist(),
                      "damping_std": np.asarray(fit.modes.damping_std).tolist(),
                      "damping_std_model": np.asarray(fit.model_std["damping"]).tolist(),
                      "excitation": fit.layout.excitation, "check": diagram.excitation_check.to_dict(),
                      "warnings": [str(w.message)[:200] for w in caught]}
        if peer is not None:
            p = peer(y, 40.0, np.asarray(fit.modes.frequency))
            htc[setup]["pyoma2"] = {k: np.asarray(p[k]).tolist() for k in ("frequency", "damping", "frequency_std",
                                                                           "damping_std")}
    a, b = htc[1], htc[2]
    pairs = vgjax.pair_modes(_modes(a["frequency"], a["damping"], np.eye(len(a["frequency"]))),
                             np.asarray(b["frequency"]), frequency_tol=0.03)
    agreement = []
    for j, i in enumerate(pairs):
        if i < 0:
            continue
        row = {"setup1_mode": int(i) + 1, "setup2_mode": j + 1}
        for key in ("frequency", "damping"):
            d = a[key][i] - b[key][j]
            s = np.hypot(a[f"{key}_std"][i], b[f"{key}_std"][j])
            row[f"{key}_difference_in_std"] = float(d / s)
            if "pyoma2" in a:
                pa, pb = a["pyoma2"], b["pyoma2"]
                row[f"pyoma2_{key}_difference_in_std"] = float((pa[key][i] - pb[key][j])
                                                               / np.hypot(pa[f"{key}_std"][i], pb[f"{key}_std"][j]))
        agreement.append(row)
    out["htc"] = {"setups": htc, "agreement": agreement}
    y = np.load(DATA / "koma_shearframe_sim" / "data_shearframe.npy")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        fit = vgjax.refine_signals(y, 12.0, vgjax.identify(y, 12.0))
    structure = simulate.shear_frame()
    exact = structure.modes()
    newmark = _newmark_poles(structure, 12.0)
    idx = vgjax.pair_modes(fit.modes, newmark[:, 0], frequency_tol=0.02)  # frequency alone: the shapes are those
    m = fit.modes.take(idx)
    out["koma"] = {"frequency": m.frequency.tolist(), "damping": m.damping.tolist(),
                   "frequency_std": m.frequency_std.tolist(), "damping_std": m.damping_std.tolist(),
                   "exact": {"frequency": np.asarray(exact.frequency).tolist(),
                             "damping": np.asarray(exact.damping).tolist()},
                   "newmark": {"frequency": newmark[:, 0].tolist(), "damping": newmark[:, 1].tolist()}}
    return out


# -- report --------------------------------------------------------------------------------
def _cov(e, kind="std"):
    c = e[kind]
    lo, hi = c["interval"]
    return f"{100 * c['coverage']:.0f} % [{100 * lo:.0f}, {100 * hi:.0f}]"


def write(results, n_records):
    rows = []
    labels = {"free_ar1": "free decay, AR(1) 0.85 + drift", "free_nonlinear": "free decay, amplitude-dependent damping",
              "ambient_frame": "ambient shear frame (KOMA's k, m, c)", "ambient_stereo": "ambient antenna, stereo pixels"}
    for case, label in labels.items():
        if case not in results:
            continue
        res = results[case]
        peer = {(e["mode"], e["parameter"]): e for e in res.get("pyoma2_summary", [])}
        for e in res["summary"]:
            p = peer.get((e["mode"], e["parameter"]))
            rows.append([label, str(e["mode"]), e["parameter"], f"{e['found']}/{e['records']}",
                         _cov(e, "std"), _cov(e, "model"), f"{e['rmse']:.3g}" if e["rmse"] is not None else "—",
                         f"{e['std']['mean_std']:.3g}" if e["std"]["mean_std"] else "—",
                         "—" if p is None else _cov(p, "std"),
                         "—" if p is None or p["rmse"] is None else f"{p['rmse']:.3g}"])
    notes = ["Coverage: the share of records whose 95 % interval (estimate ± 1.96 std) contains the truth, with its "
             "90 % Wilson interval; 'reported' is what Fit.modes carries, 'model-based' Fit.model_std."]
    if "bootstrap_summary" in results.get("free_ar1", {}):
        notes.append("Moving-block bootstrap check (vgjax.block_bootstrap, 100 resamples, first "
                     f"{results['free_ar1'].get('bootstrap_records', N_BOOTSTRAP_RECORDS)} records of free_ar1): " + "; ".join(
                         f"mode {e['mode']} {e['parameter']}: RMSE {e['rmse']:.3g}, mean reported std "
                         f"{e['std']['mean_std']:.3g}, mean bootstrap std {e['bootstrap']['mean_std']:.3g}, bootstrap "
                         f"coverage {_cov(e, 'bootstrap')}" for e in results["free_ar1"]["bootstrap_summary"]))
    if "free_nonlinear" in results:
        small = {(e["mode"], e["parameter"]): e for e in results["free_nonlinear"]["summary_small_amplitude"]}
        notes.append("Amplitude-dependent damping: truth = the pseudo-true value (the fit of the noise-free record, "
                     f"{results['free_nonlinear']['pseudo_true']}); against the small-amplitude values "
                     f"({results['free_nonlinear']['small_amplitude']}) the reported intervals cover "
                     + ", ".join(f"mode {k[0]} {k[1]} {_cov(e)}" for k, e in small.items()) + ".")
    for case in ("free_ar1", "free_nonlinear", "ambient_frame", "ambient_stereo"):
        if case in results:
            r = results[case]["rows"]
            notes.append(f"{case}: excitation taken as " + ", ".join(
                f"{k} {sum(x['excitation'] == k for x in r)}" for k in ("free", "ambient")) +
                f" of {len(r)}; residual whiteness rejected in {sum(x['not_white'] > 0 for x in r)} fits.")
    if "same_records_vgjax_summary" in results.get("ambient_frame", {}):
        n_peer = len(results["ambient_frame"]["pyoma2_rows"])
        notes.append(f"pyOMA2 ran on the first {n_peer} ambient_frame records; vgjax on the same {n_peer}: " + "; ".join(
            f"mode {e['mode']} {e['parameter']}: RMSE {e['rmse']:.3g}, coverage {_cov(e)}"
            for e in results["ambient_frame"]["same_records_vgjax_summary"]))
    if "ambient_frame" in results and results["ambient_frame"].get("pyoma2_settings"):
        notes.append(f"pyOMA2 settings: {results['ambient_frame']['pyoma2_settings']}; median seconds per record: "
                     f"{results['ambient_frame']['seconds_median']}.")
    if "real" in results:
        htc = results["real"]["htc"]
        for setup, v in htc["setups"].items():
            notes.append(f"HTC setup {setup} ({v['excitation']}): " + "; ".join(
                f"{f:.4f} ± {sf:.4f} Hz, {100 * z:.2f} ± {100 * sz:.2f} %" for f, z, sf, sz in
                zip(v["frequency"], v["damping"], v["frequency_std"], v["damping_std"])))
        notes.append("HTC setups 1 vs 2, difference in combined standard errors: " + "; ".join(
            f"mode {a['setup1_mode']}/{a['setup2_mode']}: f {a['frequency_difference_in_std']:+.1f}, "
            f"ζ {a['damping_difference_in_std']:+.1f}" + (
                f" (pyOMA2 f {a['pyoma2_frequency_difference_in_std']:+.1f}, ζ {a['pyoma2_damping_difference_in_std']:+.1f})"
                if "pyoma2_frequency_difference_in_std" in a else "") for a in htc["agreement"]))
        k = results["real"]["koma"]
        notes.append("KOMA shipped record: " + "; ".join(
            f"{f:.4f} ± {sf:.4f} Hz (exact {fe:.4f}, Newmark {fn:.4f}), {100 * z:.2f} ± {100 * sz:.2f} % (exact "
            f"{100 * ze:.2f}, Newmark {100 * zn:.2f})" for f, sf, fe, fn, z, sz, ze, zn in zip(
                k["frequency"], k["frequency_std"], k["exact"]["frequency"], k["newmark"]["frequency"], k["damping"],
                k["damping_std"], k["exact"]["damping"], k["newmark"]["damping"])))
    report("uncertainty", "Standard errors: coverage over independent records, ambient fits, real repeats",
           f"{n_records} records per simulated case (`python benchmarks/uncertainty.py --records {n_records}`).",
           ["case", "mode", "parameter", "found", "coverage, reported", "coverage, model-based", "RMSE",
            "mean reported std", "pyOMA2 SSI-cov coverage", "pyOMA2 RMSE"], rows, "\n\n".join(notes),
           {"records": n_records, "results": _plain(results)})


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--records", type=int, default=100)
    parser.add_argument("--cases", default=",".join(CASES))
    parser.add_argument("--bootstrap-records", type=int, default=N_BOOTSTRAP_RECORDS,
                        help="free_ar1 records also bootstrapped (100 resamples each)")
    parser.add_argument("--merge", action="store_true", help="add to the existing results file (other cases kept)")
    parser.add_argument("--peer-records", type=int, help="pyOMA2 on the first this many ambient_frame records only "
                                                         "(about 75 s each on 2 cores)")
    args = parser.parse_args()
    cases = args.cases.split(",")
    results = {}
    path = RESULTS / "uncertainty.json"
    if args.merge and path.exists():
        results = _nan(json.loads(path.read_text())["results"])
    peer = None
    try:
        from _pyoma import pyoma2_ssicov as peer
    except ImportError:
        pass
    for case in cases:
        t0 = time.perf_counter()
        if case == "real":
            results[case] = real(peer)
        elif case == "ambient_frame":
            results[case] = ambient_frame(args.records, peer_records=args.peer_records)
        elif case == "free_ar1":
            results[case] = free_ar1(args.records, args.bootstrap_records)
        else:
            results[case] = globals()[case](args.records)
        print(f"{case}: {time.perf_counter() - t0:.0f} s", flush=True)
        write(results, args.records)


if __name__ == "__main__":
    main()

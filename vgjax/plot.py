"""Figures (matplotlib). Every function returns the figure; pass ``path`` to save a PNG."""

from __future__ import annotations

import numpy as np

from vgjax import validation
from vgjax.errors import InputError

__all__ = ["displacement", "stabilization_diagram", "mode_shapes", "mode_animation", "mac_matrix", "compare",
           "monte_carlo", "trends", "layout", "design", "rate_duration", "neighbour_edges"]


def _finish(fig, path):
    if path is not None:
        fig.savefig(path, dpi=120, bbox_inches="tight")
    return fig


def _figure(*args, **kwargs):
    import matplotlib.pyplot as plt  # imported on first use: keeps `import vgjax` light

    return plt.subplots(*args, **kwargs)


def displacement(time, X, point: int, *, truth=None, path=None, title=None):
    """Displacement of one target in X, Y, Z against time, like Xu et al. (2014) Figs. 11–13.

    Args:
        time: ``(T,)`` s. X: ``(T, P, 3)`` displacement, mm. point: target index (0-based,
            as in the arrays; the title says so).
        truth: optional ``(T, P, 3)`` true displacement, drawn dashed on top of the
            measurement so both stay visible.
        title: default ``"target index {point}"``.
    """
    fig, axes = _figure(3, 1, figsize=(8, 6.5), sharex=True)
    for a, ax in enumerate(axes):
        ax.plot(time, X[:, point, a], lw=1.2, color="tab:blue", label="measured")
        if truth is not None:
            ax.plot(time, truth[:, point, a], color="k", lw=0.8, ls=(0, (4, 3)), label="truth")
        ax.set_ylabel(f"{'XYZ'[a]} displacement [mm]")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right")
    axes[-1].set_xlabel("time [s]")
    axes[0].set_title(title or f"target index {point}")
    fig.tight_layout()
    return _finish(fig, path)


def stabilization_diagram(diagram, *, modes=None, y=None, fmax=None, units: str | None = None, path=None):
    """Stabilization diagram: poles per model order, stable ones highlighted.

    Args:
        diagram: a :class:`vgjax.Stabilization`.
        modes: optional selected :class:`vgjax.Modes`, drawn as dashed vertical lines.
        y: optional ``(T, ...)`` data, as given to :func:`vgjax.identify` (before its
            decimation); the mean over channels of its single-sided
            amplitude spectrum ``2 |FFT| / T`` is drawn behind (log scale, in the data's
            units), its axis spanning the spectrum's top four decades.
        fmax: upper frequency limit, Hz.
        units: the data's units for the spectrum's axis label, e.g. ``"mm"``.
    """
    fig, ax = _figure(figsize=(9, 5.5))
    K, M = diagram.frequency.shape
    orders = np.repeat(diagram.orders[:, None], M, axis=1)
    v = diagram.valid
    st = diagram.stable & v
    fmax = fmax or float(np.nanmax(np.where(st, diagram.frequency, np.nan)) * 1.2 if st.any() else diagram.fs / 2)
    if y is not None:
        yy = np.asarray(y).reshape(len(y), -1)
        spec = 2.0 / len(yy) * np.mean(np.abs(np.fft.rfft(yy - yy.mean(0), axis=0)), axis=1)
        freqs = np.fft.rfftfreq(len(yy), 1 / (diagram.fs * diagram.decimation))  # y: the data given to identify
        ax2 = ax.twinx()
        keep = (freqs > 0) & (freqs <= fmax)
        ax2.semilogy(freqs[keep], spec[keep], color="0.75", lw=0.8, zorder=0)
        top = float(np.max(spec[keep])) if keep.any() and np.max(spec[keep]) > 0 else 1.0
        ax2.set_ylim(top * 1e-4, top * 2.0)
        ax2.set_ylabel(f"mean amplitude spectrum [{units or 'units of y'}]")
        ax.set_zorder(ax2.get_zorder() + 1)
        ax.patch.set_visible(False)
    ax.plot(diagram.frequency[v & ~st], orders[v & ~st], "x", color="tab:red", ms=4, alpha=0.5, label="unstable")
    ax.plot(diagram.frequency[st], orders[st], "o", mfc="none", color="tab:blue", ms=5, label="stable (f, ζ, MAC)")
    if modes is not None:
        for k, f in enumerate(np.asarray(modes.frequency)):
            ax.axvline(f, color="k", lw=0.8, ls="--", label="selected modes" if k == 0 else None)
    ax.set_xlim(0, fmax)
    ax.set_xlabel("frequency [Hz]")
    ax.set_ylabel("model order")
    rate = "" if diagram.decimation == 1 else f", data decimated {diagram.decimation}× to {diagram.fs:g} Hz"
    ax.set_title(f"ERA stabilization diagram ({diagram.block_rows} block rows = {diagram.horizon_s:.3g} s{rate})")
    ax.legend(loc="lower right")
    fig.tight_layout()
    return _finish(fig, path)


def neighbour_edges(X0, k: int = 2) -> np.ndarray:
    """Lines to draw between targets: each target to its ``k`` nearest neighbours.

    Args:
        X0: ``(P, 3)`` positions, mm (rows with NaN get no lines).

    Returns:
        ``(E, 2)`` target index pairs, each pair once.
    """
    X0 = np.asarray(X0, dtype=float)
    ok = np.nonzero(np.all(np.isfinite(X0), axis=1))[0]
    if len(ok) < 2:
        return np.zeros((0, 2), int)
    d = np.linalg.norm(X0[ok, None] - X0[None, ok], axis=-1)
    np.fill_diagonal(d, np.inf)
    near = np.argsort(d, axis=1)[:, : min(k, len(ok) - 1)]
    pairs = {tuple(sorted((int(ok[i]), int(ok[j])))) for i in range(len(ok)) for j in near[i]}
    return np.array(sorted(pairs), int).reshape(-1, 2)


def _mode_geometry(X0, scale, edges):
    """``(X0, half-width of the axes, drawn peak displacement, edges)`` for the 3D mode plots."""
    X0 = np.asarray(X0, dtype=float)
    size = np.nanmax(np.ptp(X0, axis=0))
    scale = 0.15 * size if scale is None else scale
    edges = neighbour_edges(X0) if edges is None else np.asarray(edges, int)
    return X0, 0.5 * size + scale, scale, edges


def _mode_axes(ax, X0, D, edges, lim):
    """Draw the rest geometry (grey) and the deformed one ``D``; return the deformed
    edge lines and the marker line, for animation."""
    moving = []
    for i, j in edges:
        ax.plot(*X0[[i, j]].T, color="0.7", lw=1)
        moving += ax.plot(*D[[i, j]].T, color="tab:blue", lw=1.5)
    (markers,) = ax.plot(*D.T, "o", color="tab:blue", ms=3)
    ax.set_xlabel("X [mm]", fontsize=8)
    ax.set_ylabel("Y [mm]", fontsize=8)
    ax.set_zlabel("Z [mm]", fontsize=8)
    ax.tick_params(labelsize=7)
    for setter, centre in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), np.nanmean(X0, axis=0)):
        setter(centre - lim, centre + lim)
    return moving, markers


def _mode_title(modes, i):
    return f"mode {i + 1}: {float(modes.frequency[i]):.3f} Hz, ζ = {100 * float(modes.damping[i]):.3f} %"


def mode_shapes(X0, modes, *, scale: float | None = None, edges=None, imaginary: bool = False, path=None):
    """Mode shapes on the target geometry in 3D: undeformed (grey) and deformed (colour).

    Each shape is normalised to unit peak (:meth:`vgjax.Modes.normalized`) and drawn with
    its peak displacement ``scale`` mm, the figure's note says so: the drawn size is not
    the measured amplitude.

    Args:
        X0: ``(P, 3)`` rest positions, mm. modes: :class:`vgjax.Modes` with shapes ``(n, P, 3)``.
        scale: drawn peak displacement, mm (default 15 % of the geometry's size).
        edges: ``(E, 2)`` target pairs joined by lines (default :func:`neighbour_edges`).
        imaginary: also draw the imaginary part (orange, dashed): how far the mode is from
            a real, proportionally damped one.
    """
    import matplotlib.pyplot as plt

    X0, lim, scale, edges = _mode_geometry(X0, scale, edges)
    shapes = np.nan_to_num(modes.normalized())
    n = shapes.shape[0]
    cols = min(n, 3)
    rows = int(np.ceil(n / cols))
    fig = plt.figure(figsize=(4.2 * cols, 4.0 * rows + 0.4))
    for i in range(n):
        ax = fig.add_subplot(rows, cols, i + 1, projection="3d")
        _mode_axes(ax, X0, X0 + scale * shapes[i].real, edges, lim)
        if imaginary:
            for a, b in edges:
                ax.plot(*(X0 + scale * shapes[i].imag)[[a, b]].T, color="tab:orange", lw=1.0, ls="--")
        ax.set_title(_mode_title(modes, i), fontsize=9)
    fig.text(0.5, 0.005, f"shapes normalised to unit peak and drawn with a peak displacement of {scale:.3g} mm "
             f"on the mm axes (not the measured amplitude); grey: rest geometry"
             + ("; orange dashed: imaginary part" if imaginary else ""), ha="center", va="bottom", fontsize=8)
    fig.tight_layout(rect=(0, 0.03, 1, 1))
    return _finish(fig, path)


def mode_animation(X0, modes, mode: int, path, *, scale: float | None = None, frames: int = 16, fps: int = 8,
                   edges=None):
    """Animated GIF of one mode shape oscillating about the rest geometry (one period).

    The complex shape ``ψ`` is drawn as ``Re(ψ e^{iφ})`` for ``φ`` over one cycle, so
    non-proportional (complex) modes show their travelling-wave part.

    Args:
        X0: ``(P, 3)`` rest positions, mm.
        modes: :class:`vgjax.Modes`.
        mode: index (0-based).
        path: ``.gif`` file.
        scale: peak displacement drawn, mm (default 15 % of the size).
        frames: frames per cycle.
        fps: playback rate, frames/s.
        edges: ``(E, 2)`` target pairs joined by lines (default :func:`neighbour_edges`).
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from PIL import Image

    frames = validation.positive("frames", frames, integer=True)
    fps = validation.positive("fps", fps)
    if not (isinstance(mode, (int, np.integer)) and 0 <= mode < modes.n_modes):
        raise InputError(f"mode must be an index in [0, {modes.n_modes}), got {mode!r}")
    X0, lim, scale, edges = _mode_geometry(X0, scale, edges)
    shape = np.nan_to_num(modes.normalized()[mode])
    fig = Figure(figsize=(5, 4.6), dpi=80)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_subplot(projection="3d")
    moving, markers = _mode_axes(ax, X0, X0 + scale * shape.real, edges, lim)
    ax.set_title(_mode_title(modes, mode), fontsize=9)
    artists = [*moving, markers]
    # blitted by hand (an Animation's save draws every frame whole: the 3D axes, ticks and
    # labels took 90 % of the time): the figure without the moving artists once, then per
    # frame that background and the artists moved over it
    for artist in artists:
        artist.set_animated(True)
    canvas.draw()
    background = canvas.copy_from_bbox(fig.bbox)
    images = []
    for k in range(frames):
        D = X0 + scale * (shape * np.exp(2j * np.pi * k / frames)).real
        for line, (i, j) in zip(moving, edges):
            line.set_data_3d(*D[[i, j]].T)
        markers.set_data_3d(*D.T)
        canvas.restore_region(background)
        for artist in artists:
            ax.draw_artist(artist)
        images.append(Image.fromarray(np.asarray(canvas.buffer_rgba())).convert("RGB"))
    images[0].save(str(path), save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)
    return path


def mac_matrix(modes_a, modes_b=None, *, labels=("", ""), title=None, path=None):
    """MAC matrix as a heat map with the values written in (auto-MAC without ``modes_b``).

    Args:
        modes_a: :class:`vgjax.Modes` (or ``(n, ...)`` shape arrays); NaN entries
            (targets a method dropped) count as zero.
        modes_b: the same for the other set (default: ``modes_a``).
        labels: axis names, e.g. ``("two-stage", "joint")``.
        title: default: what is compared, e.g. ``"MAC: two-stage modes vs joint modes"``
            or ``"auto-MAC of the joint modes"``.
    """
    from vgjax.eigensystem import mac

    def shapes(m):
        return np.nan_to_num(np.asarray(getattr(m, "shapes", m)))

    a = shapes(modes_a)
    b = a if modes_b is None else shapes(modes_b)
    M = mac(a, b)
    fig, ax = _figure(figsize=(1.0 + 0.75 * M.shape[1], 0.8 + 0.7 * M.shape[0]))
    im = ax.imshow(M, vmin=0, vmax=1, cmap="Blues")
    for i in range(M.shape[0]):
        for j in range(M.shape[1]):
            ax.text(j, i, f"{M[i, j]:.2f}", ha="center", va="center", fontsize=8,
                    color="white" if M[i, j] > 0.6 else "black")
    name_a, name_b = labels
    ax.set_xticks(range(M.shape[1]), [f"{j + 1}" for j in range(M.shape[1])])
    ax.set_yticks(range(M.shape[0]), [f"{i + 1}" for i in range(M.shape[0])])
    ax.set_xlabel(f"{name_b or name_a} mode".strip())
    ax.set_ylabel(f"{name_a} mode".strip())
    if title is None:
        title = (f"auto-MAC of the {name_a} modes".replace("  ", " ") if modes_b is None
                 else f"MAC: {name_a} modes vs {name_b} modes")
    ax.set_title(title, fontsize=9)
    fig.colorbar(im, ax=ax, shrink=0.8, label="MAC")
    fig.tight_layout()
    return _finish(fig, path)


def compare(results, *, labels=None, truth=None, path=None):
    """Frequencies and damping ratios of several results side by side, with ±1 standard error bars.

    Args:
        results: list of :class:`vgjax.Results` or :class:`vgjax.Modes` (e.g. two-stage
            and joint) holding the same modes in the same order (NaN for a mode a method
            did not identify: marked "not identified"). Those without standard errors
            (two-stage ERA gives none) get no bars, and their legend entry says so.
        labels: legend names (default: each result's ``method``).
        truth: optional ``(frequency_hz, damping_ratio)`` arrays: then the absolute error
            relative to the truth is drawn in percent on log axes, filled markers for
            estimates above the truth and open ones below, with the axes spanning every
            point (errors under 1e-6 % are drawn at 1e-6 % and marked as such).
    """
    labels = [getattr(r, "method", f"result {k + 1}") for k, r in enumerate(results)] if labels is None else labels
    results = [getattr(r, "modes", r) for r in results]
    fig, axes = _figure(1, 2, figsize=(10, 4.2))
    width = 0.8 / len(results)
    floor = 1e-6
    colours = [f"C{k}" for k in range(len(results))]
    for k, m in enumerate(results):
        x = np.arange(m.n_modes) + (k - (len(results) - 1) / 2) * width
        label = labels[k] + ("" if m.frequency_std is not None else " (no standard errors)")
        for ax, value, std, t in ((axes[0], m.frequency, m.frequency_std, None if truth is None else truth[0]),
                                  (axes[1], m.damping, m.damping_std, None if truth is None else truth[1])):
            v = np.asarray(value, float)
            s = None if std is None else np.asarray(std, float)
            for i in np.nonzero(~np.isfinite(v))[0]:
                ax.annotate("not\nidentified", (x[i], 0.02), xycoords=("data", "axes fraction"), ha="center",
                            fontsize=7, color=colours[k])
            if t is None:
                ax.errorbar(x, v, yerr=s, fmt="o", ms=5, capsize=3, color=colours[k], label=label)
                continue
            t = np.asarray(t, float)[: len(v)]
            err = 100 * (v / t - 1)
            mag = np.maximum(np.abs(err), floor)
            if s is not None:  # the standard error on the same axis: |error| below it is within 1 std
                ax.plot(x, np.maximum(100 * s / t, floor), "_", ms=16, mew=2, color=colours[k],
                        label=f"{labels[k]}: 1 standard error" if ax is axes[0] else None)
            up, down = err >= 0, err < 0
            ax.plot(x[up], mag[up], "o", ms=6, color=colours[k], label=label)
            ax.plot(x[down], mag[down], "o", ms=6, mfc="white", color=colours[k])
            for i in np.nonzero(np.abs(err) < floor)[0]:
                ax.annotate(f"< {floor:g} %", (x[i], floor), textcoords="offset points", xytext=(0, 6),
                            ha="center", fontsize=7)
    for ax, name in zip(axes, ("frequency", "damping ratio")):
        n = results[0].n_modes
        ax.set_xticks(range(n), [f"{i + 1}" for i in range(n)])
        ax.set_xlabel("mode")
        ax.grid(alpha=0.3, which="both")
        if truth is not None:
            ax.set_yscale("log")
            ax.set_ylabel(f"|{name} error| [% of true]")
        else:
            ax.margins(y=0.12)
            ax.set_ylabel("frequency [Hz]" if name == "frequency" else "damping ratio [-]")
    if truth is not None:
        axes[0].plot([], [], "o", color="0.4", label="above the truth")
        axes[0].plot([], [], "o", mfc="white", color="0.4", label="below the truth")
    axes[0].legend(fontsize=8)
    axes[0].set_title("frequency (error bars: ±1 standard error)" if truth is None else "frequency", fontsize=9)
    axes[1].set_title("damping ratio", fontsize=9)
    fig.tight_layout()
    return _finish(fig, path)


def monte_carlo(rows, *, arm: str = "true cameras", path=None):
    """RMSE against pixel noise for two-stage and joint fits with the CRLB, and the joint
    fit's efficiency CRLB/MSE with its bootstrap interval.

    Args:
        rows: the ``rows`` of ``benchmarks/results/two_stage_vs_joint.json``: dicts with
            ``noise_px``, ``mode`` (1-based), ``parameter`` (``"frequency"``, ``"damping"``;
            ``"shape"`` rows are skipped), ``true``, ``two_stage_rmse``, ``joint_rmse``,
            ``crlb_std``, ``efficiency``, ``efficiency_lo``, ``efficiency_hi`` and, where the
            Monte Carlo has several arms, ``arm``.
        arm: which arm's rows to draw (rows without an ``arm`` key are always drawn).
    """
    from matplotlib.ticker import NullFormatter

    rows = [r for r in rows if r.get("arm", arm) == arm and r["parameter"] in ("frequency", "damping")]
    if not rows:
        raise InputError(f"monte_carlo: no frequency or damping rows of arm {arm!r}")

    noise = np.array(sorted({r["noise_px"] for r in rows}))
    n = max(r["mode"] for r in rows)
    true_f = {r["mode"]: r["true"] for r in rows if r["parameter"] == "frequency"}
    fig, axes = _figure(1, 3, figsize=(15, 4.4))
    import matplotlib.pyplot as plt

    colours = plt.cm.viridis(np.linspace(0, 0.9, n))
    for q, (name, unit, scale) in enumerate((("frequency", "Hz", 1.0), ("damping", "% (ratio × 100)", 100.0))):
        ax = axes[q]
        for k in range(n):
            sel = [r for r in rows if r["mode"] == k + 1 and r["parameter"] == name]
            ax.loglog(noise, [scale * r["two_stage_rmse"] for r in sel], "s--", color=colours[k], mfc="none")
            ax.loglog(noise, [scale * r["joint_rmse"] for r in sel], "o-", color=colours[k],
                      label=f"mode {k + 1} ({true_f[k + 1]:.2f} Hz)")
            ax.loglog(noise, [scale * r["crlb_std"] for r in sel], ":", color=colours[k])
        ax.set_xlabel("pixel noise [px]")
        ax.set_ylabel(f"RMSE of {name} [{unit}]")
        ax.set_title(f"{name}: joint (o, solid), two-stage (□, dashed), CRLB (dotted)", fontsize=9)
        ax.grid(True, which="both", alpha=0.3)
    axes[0].legend(fontsize=8)
    ax = axes[2]
    for k in range(n):
        for q, (name, marker) in enumerate((("frequency", "o"), ("damping", "^"))):
            sel = [r for r in rows if r["mode"] == k + 1 and r["parameter"] == name]
            e = np.array([r["efficiency"] for r in sel])
            err = np.array([[r["efficiency"] - r["efficiency_lo"] for r in sel],
                            [r["efficiency_hi"] - r["efficiency"] for r in sel]])
            ax.errorbar(noise * (1 + 0.04 * (2 * k + q - n)), e, yerr=err, fmt=marker, color=colours[k], ms=4,
                        capsize=2, label=f"mode {k + 1} {name}" if k == 0 else None)
    ax.axhline(1.0, color="k", lw=0.8)
    ax.set_xscale("log")
    ax.set_xlabel("pixel noise [px]")
    ax.set_ylabel("joint efficiency CRLB / MSE")
    ax.set_title("joint-fit efficiency with 90 % bootstrap interval (o f, ^ ζ)", fontsize=9)
    ax.legend(fontsize=8)
    ax.grid(True, which="both", alpha=0.3)
    for ax in axes:
        ax.set_xticks(noise, [f"{v:g}" for v in noise])
        ax.xaxis.set_minor_formatter(NullFormatter())
    fig.tight_layout()
    return _finish(fig, path)


def trends(rows, *, path=None):
    """Frequency (as the change from its reference mode's, %) and damping of each tracked
    mode against the recording time, with the standard errors as error bars (a monitoring
    campaign, :func:`vgjax.batch.run`).

    Args:
        rows: the table of :class:`vgjax.batch.Campaign` (dicts with ``time`` ISO 8601,
            ``status``, ``mode``, ``reference_frequency_hz``, ``frequency_hz``,
            ``frequency_std_hz``, ``damping_ratio``, ``damping_std``); failed recordings
            are marked on the time axis.
    """
    import datetime

    import matplotlib.dates as mdates
    import matplotlib.pyplot as plt

    fig, axes = _figure(2, 1, figsize=(9, 6.5), sharex=True)
    ok = [r for r in rows if r.get("mode") is not None and r.get("frequency_hz") is not None
          and np.isfinite(r["frequency_hz"])]
    modes = sorted({r["mode"] for r in ok})
    colours = plt.cm.viridis(np.linspace(0, 0.9, max(len(modes), 1)))
    when = lambda r: datetime.datetime.fromisoformat(r["time"])  # noqa: E731
    for k, mode in enumerate(modes):
        sel = [r for r in ok if r["mode"] == mode]
        t = [when(r) for r in sel]
        ref = sel[0]["reference_frequency_hz"]
        for ax, key, scale in ((axes[0], "frequency", 100.0 / ref), (axes[1], "damping", 100.0)):
            value = np.array([r["frequency_hz"] - ref if key == "frequency" else r["damping_ratio"] for r in sel])
            value = value * scale
            std = [r["frequency_std_hz" if key == "frequency" else "damping_std"] for r in sel]
            err = None if any(s is None for s in std) else np.array(std, float) * scale
            ax.errorbar(t, value, yerr=err, fmt="o-", ms=3, capsize=2, color=colours[k],
                        label=f"mode {mode} (reference {ref:.3g} Hz)")
    failed = [when(r) for r in rows if r.get("status") == "error"]
    for ax in axes:
        for t in failed:
            ax.axvline(t, color="r", lw=0.8, alpha=0.5)
        ax.grid(True, alpha=0.3)
    axes[0].set_ylabel("frequency change from the reference [%]")
    axes[1].set_ylabel("damping ratio [%]")
    axes[1].set_xlabel("recording time")
    axes[0].set_title("tracked modes across recordings (error bars: reported standard errors; red lines: failed "
                      "recordings)", fontsize=9)
    if modes:
        axes[0].legend(fontsize=8)
    axes[1].xaxis.set_major_formatter(mdates.ConciseDateFormatter(mdates.AutoDateLocator()))
    fig.tight_layout()
    return _finish(fig, path)


def _frustum(ax, cam, depth, colour, label=None):
    """Draw one camera as a pyramid from its centre to the image corners at ``depth`` mm."""
    w, h = cam.image_size
    K = np.asarray(cam.K)
    R, C = np.asarray(cam.R), np.asarray(cam.center)
    corners = np.array([[0, 0], [w, 0], [w, h], [0, h]], float)
    rays = np.linalg.solve(K, np.c_[corners, np.ones(4)].T).T * depth  # camera frame
    world = rays @ R + C  # R^T x + C
    for p in world:
        ax.plot(*np.c_[C, p], color=colour, lw=0.8)
    ring = np.r_[world, world[:1]]
    ax.plot(ring[:, 0], ring[:, 1], ring[:, 2], color=colour, lw=1.2, label=label)


def layout(cameras, X0, *, ax=None, colour="C0", label="cameras", rays: bool = True, path=None):
    """Cameras as frusta, the targets and (optionally) the view rays from each camera to
    each target, in 3D (mm, world frame).

    Args:
        cameras: :class:`vgjax.Camera` list with image sizes. X0: ``(P, 3)`` targets, mm.
        ax: a 3D axes to draw into (default: a new figure).
    """
    X0 = np.asarray(X0, float)
    if ax is None:
        import matplotlib.pyplot as plt

        fig = plt.figure(figsize=(6.5, 5.5))
        ax = fig.add_subplot(projection="3d")
    fig = ax.figure
    depth = 0.25 * float(np.median([np.linalg.norm(np.asarray(c.center) - X0.mean(0)) for c in cameras]))
    for k, cam in enumerate(cameras):
        _frustum(ax, cam, depth, colour, label=label if k == 0 else None)
        C = np.asarray(cam.center)
        ax.text(*C, f" {k}", color=colour, fontsize=8)
        if rays:
            for x in X0:
                ax.plot(*np.c_[C, x], color=colour, lw=0.3, alpha=0.3)
    ax.scatter(X0[:, 0], X0[:, 1], X0[:, 2], s=8, color="k")
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("y [mm]")
    ax.set_zlabel("z [mm]")
    pts = np.r_[X0, [np.asarray(c.center) for c in cameras]]
    mid, half = pts.mean(0), (pts.max(0) - pts.min(0)).max() / 2
    ax.set_xlim(mid[0] - half, mid[0] + half)
    ax.set_ylim(mid[1] - half, mid[1] + half)
    ax.set_zlim(mid[2] - half, mid[2] + half)
    return _finish(fig, path)


def design(design, X0, *, path=None):
    """A :class:`vgjax.design.Design`: the layout before (grey) and after (blue), and the
    damping bound per mode before and after (relative to the predicted damping)."""
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(13, 5))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    layout(design.cameras_start, X0, ax=ax, colour="0.6", label="start", rays=False)
    layout(design.cameras, X0, ax=ax, colour="C0", label="plan")
    ax.legend(fontsize=8)
    ax.set_title(f"camera layout (criterion {design.criterion!r}: {design.value_before:.3g} -> "
                 f"{design.value_after:.3g})", fontsize=9)
    ax2 = fig.add_subplot(1, 2, 2)
    z_before, z_after = np.asarray(design.bound_before["damping"]), np.asarray(design.bound_after["damping"])
    n = z_before.size
    x = np.arange(n) + 1
    ax2.bar(x - 0.2, 100 * z_before, width=0.4, color="0.6", label="start")
    ax2.bar(x + 0.2, 100 * z_after, width=0.4, color="C0", label="plan")
    for k in range(n):
        ax2.text(x[k] + 0.2, 100 * z_after[k], f"{design.gain[k]:.2f}x", ha="center", va="bottom", fontsize=8)
    ax2.set_xticks(x)
    ax2.set_xlabel("mode")
    ax2.set_ylabel("CRLB of the damping ratio [% points]")
    ax2.set_yscale("log")
    ax2.set_title("bound per mode (label: predicted gain, start / plan)", fontsize=9)
    ax2.legend(fontsize=8)
    ax2.grid(True, axis="y", which="both", alpha=0.3)
    fig.tight_layout()
    return _finish(fig, path)


def rate_duration(table, *, path=None):
    """The damping bound of every mode against the record length, one line per frame rate
    (:func:`vgjax.design.choose_rate_and_duration`); relative to the predicted damping.

    Args:
        table: the dict :func:`vgjax.design.choose_rate_and_duration` returns.
    """
    import matplotlib.pyplot as plt

    from matplotlib.ticker import NullFormatter

    rel = np.asarray(table["relative_damping"])  # (R, D, n)
    R, D, n = rel.shape
    fig, axes = _figure(1, n, figsize=(3.2 * n, 3.4), sharey=True, squeeze=False)
    colours = plt.cm.plasma(np.linspace(0, 0.8, R))
    for k in range(n):
        ax = axes[0, k]
        for i in range(R):
            ax.loglog(table["durations"], 100 * rel[i, :, k], "o-", color=colours[i], ms=3,
                      label=f"{table['rates'][i]:g} fps")
        ax.set_title(f"mode {k + 1}", fontsize=9)
        ax.set_xlabel("record length [s]")
        ax.set_xticks(table["durations"], [f"{d:g}" for d in table["durations"]])
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.grid(True, which="both", alpha=0.3)
    axes[0, 0].set_ylabel("CRLB(ζ) / ζ [%]")
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    return _finish(fig, path)

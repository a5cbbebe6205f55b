"""Figures (matplotlib). Every function returns the figure; pass ``path`` to save a PNG."""

from __future__ import annotations

import numpy as np

__all__ = ["displacement", "stabilization_diagram", "mode_shapes", "mode_animation", "mac_matrix", "compare",
           "monte_carlo", "neighbour_edges"]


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
        time: ``(T,)`` s. X: ``(T, P, 3)`` displacement, mm. point: target index (0-based).
        truth: optional ``(T, P, 3)`` true displacement drawn behind.
    """
    fig, axes = _figure(3, 1, figsize=(8, 6.5), sharex=True)
    for a, ax in enumerate(axes):
        if truth is not None:
            ax.plot(time, truth[:, point, a], color="0.6", lw=2.0, label="truth")
        ax.plot(time, X[:, point, a], lw=0.8, label="measured")
        ax.set_ylabel(f"{'XYZ'[a]} displacement [mm]")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right")
    axes[-1].set_xlabel("time [s]")
    axes[0].set_title(title or f"Target {point + 1}")
    fig.tight_layout()
    return _finish(fig, path)


def stabilization_diagram(diagram, *, modes=None, y=None, fmax=None, path=None):
    """Stabilization diagram: poles per model order, stable ones highlighted.

    Args:
        diagram: a :class:`vgjax.Stabilization`.
        modes: optional selected :class:`vgjax.Modes`, drawn as vertical lines.
        y: optional ``(T, ...)`` data; its mean amplitude spectrum is drawn behind (log scale).
        fmax: upper frequency limit, Hz.
    """
    fig, ax = _figure(figsize=(9, 5.5))
    K, M = diagram.frequency.shape
    orders = np.repeat(diagram.orders[:, None], M, axis=1)
    v = diagram.valid
    st = diagram.stable & v
    fmax = fmax or float(np.nanmax(np.where(st, diagram.frequency, np.nan)) * 1.2 if st.any() else diagram.fs / 2)
    if y is not None:
        yy = np.asarray(y).reshape(len(y), -1)
        spec = np.mean(np.abs(np.fft.rfft(yy - yy.mean(0), axis=0)), axis=1)
        freqs = np.fft.rfftfreq(len(yy), 1 / diagram.fs)
        ax2 = ax.twinx()
        keep = freqs <= fmax
        ax2.semilogy(freqs[keep], spec[keep], color="0.75", lw=0.8, zorder=0)
        ax2.set_ylabel("mean amplitude spectrum [data units]")
        ax.set_zorder(ax2.get_zorder() + 1)
        ax.patch.set_visible(False)
    ax.plot(diagram.frequency[v & ~st], orders[v & ~st], "x", color="tab:red", ms=4, alpha=0.5, label="unstable")
    ax.plot(diagram.frequency[st], orders[st], "o", mfc="none", color="tab:blue", ms=5, label="stable (f, ζ, MAC)")
    if modes is not None:
        for f in np.asarray(modes.frequency):
            ax.axvline(f, color="k", lw=0.8, ls="--")
    ax.set_xlim(0, fmax)
    ax.set_xlabel("frequency [Hz]")
    ax.set_ylabel("model order")
    ax.set_title(f"ERA stabilization diagram ({diagram.block_rows} block rows)")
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


def mode_shapes(X0, modes, *, scale: float | None = None, edges=None, path=None):
    """Mode shapes on the target geometry in 3D: undeformed (grey) and deformed (colour).

    Args:
        X0: ``(P, 3)`` rest positions, mm. modes: :class:`vgjax.Modes` with shapes ``(n, P, 3)``.
        scale: drawn peak displacement, mm (default 15 % of the geometry's size).
        edges: ``(E, 2)`` target pairs joined by lines (default :func:`neighbour_edges`).
    """
    import matplotlib.pyplot as plt

    X0, lim, scale, edges = _mode_geometry(X0, scale, edges)
    shapes = modes.normalized().real
    n = shapes.shape[0]
    cols = min(n, 3)
    rows = int(np.ceil(n / cols))
    fig = plt.figure(figsize=(4.2 * cols, 4.0 * rows))
    for i in range(n):
        ax = fig.add_subplot(rows, cols, i + 1, projection="3d")
        _mode_axes(ax, X0, X0 + scale * np.nan_to_num(shapes[i]), edges, lim)
        ax.set_title(_mode_title(modes, i), fontsize=9)
    fig.tight_layout()
    return _finish(fig, path)


def mode_animation(X0, modes, mode: int, path, *, scale: float | None = None, frames: int = 16, fps: int = 8,
                   edges=None):
    """Animated GIF of one mode shape oscillating about the rest geometry (one period).

    The complex shape ``ψ`` is drawn as ``Re(ψ e^{iφ})`` for ``φ`` over one cycle, so
    non-proportional (complex) modes show their travelling-wave part.

    Args:
        X0: ``(P, 3)`` mm. modes: :class:`vgjax.Modes`. mode: index (0-based).
        path: ``.gif`` file. scale: peak displacement drawn, mm (default 15 % of the size).
        frames, fps: frames per cycle and playback rate.
    """
    import matplotlib.pyplot as plt
    from matplotlib.animation import FuncAnimation, PillowWriter

    X0, lim, scale, edges = _mode_geometry(X0, scale, edges)
    shape = np.nan_to_num(modes.normalized()[mode])
    fig = plt.figure(figsize=(5, 4.6))
    ax = fig.add_subplot(projection="3d")
    moving, markers = _mode_axes(ax, X0, X0 + scale * shape.real, edges, lim)
    ax.set_title(_mode_title(modes, mode), fontsize=9)

    def draw(k):  # move the existing artists: redrawing the 3D axes per frame is 5x slower
        D = X0 + scale * (shape * np.exp(2j * np.pi * k / frames)).real
        for line, (i, j) in zip(moving, edges):
            line.set_data_3d(*D[[i, j]].T)
        markers.set_data_3d(*D.T)
        return [*moving, markers]

    anim = FuncAnimation(fig, draw, frames=frames, blit=False)
    anim.save(str(path), writer=PillowWriter(fps=fps), dpi=80)
    plt.close(fig)
    return path


def mac_matrix(modes_a, modes_b=None, *, labels=("", ""), path=None):
    """MAC matrix as a heat map with the values written in (auto-MAC without ``modes_b``).

    Args:
        modes_a, modes_b: :class:`vgjax.Modes` (or ``(n, ...)`` shape arrays); NaN entries
            (targets a method dropped) count as zero.
        labels: axis names, e.g. ``("two-stage", "joint")``.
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
    ax.set_title("auto-MAC" if modes_b is None else "MAC")
    fig.colorbar(im, ax=ax, shrink=0.8, label="MAC")
    fig.tight_layout()
    return _finish(fig, path)


def compare(results, *, labels=None, truth=None, path=None):
    """Frequencies and damping ratios of several results side by side, with ±1 standard error bars.

    Args:
        results: list of :class:`vgjax.Results` or :class:`vgjax.Modes` (e.g. two-stage
            and joint) holding the same modes in the same order; those without standard
            errors get no bars.
        labels: legend names (default: each result's ``method``).
        truth: optional ``(frequency_hz, damping_ratio)`` arrays: then errors relative to
            the truth are drawn, in percent (symmetric log scale).
    """
    labels = [getattr(r, "method", f"result {k + 1}") for k, r in enumerate(results)] if labels is None else labels
    results = [getattr(r, "modes", r) for r in results]
    fig, axes = _figure(1, 2, figsize=(10, 4))
    width = 0.8 / len(results)
    for k, m in enumerate(results):
        x = np.arange(m.n_modes) + (k - (len(results) - 1) / 2) * width
        for ax, value, std, t in ((axes[0], m.frequency, m.frequency_std, None if truth is None else truth[0]),
                                  (axes[1], m.damping, m.damping_std, None if truth is None else truth[1])):
            v = np.asarray(value, float)
            s = None if std is None else np.asarray(std, float)
            if t is not None:
                t = np.asarray(t, float)[: len(v)]
                v, s = 100 * (v / t - 1), None if s is None else 100 * s / t
            ax.errorbar(x, v, yerr=s, fmt="o", ms=5, capsize=3, label=labels[k])
    for ax, name in zip(axes, ("frequency", "damping ratio")):
        n = results[0].n_modes
        ax.set_xticks(range(n), [f"{i + 1}" for i in range(n)])
        ax.set_xlabel("mode")
        ax.grid(alpha=0.3)
        ax.margins(y=0.12)
        if truth is not None:
            ax.axhline(0, color="k", lw=0.8)
            ax.set_yscale("symlog", linthresh=0.01 if name == "frequency" else 1.0)
            ax.set_ylabel(f"{name} error [% of true]")
        else:
            ax.set_ylabel("frequency [Hz]" if name == "frequency" else "damping ratio [-]")
    axes[0].legend()
    axes[0].set_title("frequency (error bars: ±1 standard error)", fontsize=9)
    axes[1].set_title("damping", fontsize=9)
    fig.tight_layout()
    return _finish(fig, path)


def monte_carlo(rows, *, path=None):
    """RMSE against pixel noise for two-stage and joint fits with the CRLB, and the joint
    fit's efficiency CRLB/MSE with its bootstrap interval.

    Args:
        rows: the ``rows`` of ``benchmarks/results/two_stage_vs_joint.json`` (per noise
            level, mode and parameter: ``two_stage_rmse``, ``joint_rmse``, ``crlb_std``,
            ``efficiency`` with ``efficiency_lo``/``_hi``).
    """
    from matplotlib.ticker import NullFormatter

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

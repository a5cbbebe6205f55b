"""Figures (matplotlib). Every function returns the figure; pass ``path`` to save a PNG."""

from __future__ import annotations

import numpy as np

__all__ = ["displacement", "stabilization_diagram", "mode_shapes"]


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


def mode_shapes(X0, modes, *, scale: float | None = None, path=None):
    """Mode shapes on the target geometry in 3D: undeformed (grey) and deformed (colour).

    Args:
        X0: ``(P, 3)`` rest positions, mm. modes: :class:`vgjax.Modes` with shapes ``(n, P, 3)``.
        scale: drawn peak displacement, mm (default 15 % of the geometry's size).
    """
    import matplotlib.pyplot as plt

    X0 = np.asarray(X0)
    shapes = modes.normalized().real
    n = shapes.shape[0]
    size = np.ptp(X0, axis=0).max()
    scale = 0.15 * size if scale is None else scale
    cols = min(n, 3)
    rows = int(np.ceil(n / cols))
    fig = plt.figure(figsize=(4.2 * cols, 4.0 * rows))
    ring = np.r_[np.arange(len(X0)), 0]
    for i in range(n):
        ax = fig.add_subplot(rows, cols, i + 1, projection="3d")
        D = X0 + scale * np.nan_to_num(shapes[i])
        ax.plot(*X0[ring].T, color="0.7", lw=1)
        ax.plot(*D[ring].T, "-o", color="tab:blue", ms=3, lw=1.5)
        ax.set_title(f"mode {i + 1}: {float(modes.frequency[i]):.3f} Hz, ζ = {100 * float(modes.damping[i]):.3f} %",
                     fontsize=9)
        ax.set_xlabel("X [mm]", fontsize=8)
        ax.set_ylabel("Y [mm]", fontsize=8)
        ax.set_zlabel("Z [mm]", fontsize=8)
        ax.tick_params(labelsize=7)
        lim = 0.5 * size + scale
        ax.set_xlim(-lim, lim)
        ax.set_ylim(-lim, lim)
        ax.set_zlim(-lim, lim)
    fig.tight_layout()
    return _finish(fig, path)

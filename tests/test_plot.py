"""Every figure renders, is saved, and has labelled axes with units."""

import json
import re

import matplotlib.pyplot as plt
import numpy as np
import pytest

import vgjax
from vgjax import plot

from helpers import DATA, small_identification

UNIT = re.compile(r"\[.+\]")


def _labels_have_units(fig, skip=("mode", "model order")):  # counts need no unit
    for ax in fig.axes:
        for label in (ax.get_xlabel(), ax.get_ylabel()):
            if label and not any(label.endswith(s) for s in skip):
                assert UNIT.search(label), f"axis label without unit: {label!r}"


@pytest.mark.slow
def test_static_figures_saved_with_units(tmp_path):
    ex, two, joint = small_identification()
    Y = two.displacement
    diagram = vgjax.stabilization(np.nan_to_num(Y), ex.fs, orders=range(2, 21, 2))
    figures = {
        "stabilization": plot.stabilization_diagram(diagram, modes=two.modes, y=np.nan_to_num(Y), fmax=3.0,
                                                    path=tmp_path / "stabilization.png"),
        "shapes": plot.mode_shapes(joint.X0, joint.modes, path=tmp_path / "shapes.png"),
        "displacement": plot.displacement(two.times, Y, 0, truth=ex.truth.displacement,
                                          path=tmp_path / "displacement.png"),
        "compare": plot.compare([two, joint], truth=(ex.truth.frequency, ex.truth.damping),
                                path=tmp_path / "compare.png"),
    }
    for name, fig in figures.items():
        assert (tmp_path / f"{name}.png").stat().st_size > 10_000
        _labels_have_units(fig)
    fig = plot.mac_matrix(two.modes, joint.modes, labels=("two-stage", "joint"), path=tmp_path / "mac.png")
    M = vgjax.mac(np.asarray(two.modes.shapes), np.asarray(joint.modes.shapes))
    assert np.all(np.diag(M) > 0.99)  # same modes in the same order: the diagonal the figure shows
    assert fig.axes[0].get_xlabel() == "joint mode" and fig.axes[0].get_ylabel() == "two-stage mode"
    plt.close("all")


def test_neighbour_edges_join_a_ring():
    angle = np.linspace(0, 2 * np.pi, 8, endpoint=False)
    X0 = np.c_[np.cos(angle), np.sin(angle), np.zeros(8)] * 375.0
    edges = plot.neighbour_edges(X0)
    assert len(edges) == 8 and {tuple(e) for e in edges} >= {(0, 1), (0, 7)}
    X0[3] = np.nan
    assert 3 not in plot.neighbour_edges(X0)


def test_mode_animation_gif(tmp_path):
    from PIL import Image

    _, _, joint = small_identification()
    path = plot.mode_animation(joint.X0, joint.modes, 0, tmp_path / "mode1.gif", frames=6)
    with Image.open(path) as im:
        assert im.n_frames == 6
        first = np.asarray(im.convert("L"))
        im.seek(3)  # half a cycle later the shape is mirrored: the frames differ
        assert np.abs(first.astype(int) - np.asarray(im.convert("L")).astype(int)).sum() > 0
    for kw, what in ((dict(frames=0), "frames"), (dict(fps=0), "fps"), (dict(mode=joint.modes.n_modes), "mode")):
        with pytest.raises(vgjax.InputError, match=what):
            plot.mode_animation(joint.X0, joint.modes, kw.pop("mode", 0), tmp_path / "bad.gif", **kw)
    assert not (tmp_path / "bad.gif").exists()
    plt.close("all")


def test_monte_carlo_figure_from_benchmark_table(tmp_path):
    path = DATA.parent.parent / "benchmarks" / "results" / "two_stage_vs_joint.json"
    if not path.exists():
        pytest.skip("benchmark table not in this checkout")
    fig = plot.monte_carlo(json.loads(path.read_text())["rows"], path=tmp_path / "mc.png")
    assert (tmp_path / "mc.png").stat().st_size > 10_000
    _labels_have_units(fig, skip=("CRLB / MSE",))
    plt.close("all")

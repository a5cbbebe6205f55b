"""Results files: lossless JSON + npz round trips, CSV, UFF through pyuff, atomic writes."""

import csv
import json

import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from hypothesis.extra import numpy as hnp

import vgjax
from vgjax.errors import FileFormatError, InputError
from vgjax.results import Results

from helpers import small_identification


def _same(a, b):
    if a is None or b is None:
        return a is None and b is None
    return np.array_equal(np.asarray(a), np.asarray(b), equal_nan=True)


def _assert_same(a: Results, b: Results):
    for name in ("frequency", "damping", "shapes", "emac", "mpc", "frequency_std", "damping_std"):
        assert _same(getattr(a.modes, name), getattr(b.modes, name)), name
    for name in ("X0", "X", "times", "uv", "X0_std"):
        assert _same(getattr(a, name), getattr(b, name)), name
    assert a.method == b.method and a.fs == b.fs
    assert (a.diagnostics, a.settings, a.inputs, a.software) == (b.diagnostics, b.settings, b.inputs, b.software)
    assert [c.to_dict() for c in a.cameras] == [c.to_dict() for c in b.cameras]


@pytest.mark.parametrize("which", [1, 2])
def test_save_load_round_trip_is_exact(tmp_path, which):
    res = small_identification()[which]
    json_path, npz_path = res.save(tmp_path / "run")
    assert json_path.name == "run.json" and npz_path.name == "run.npz"
    back = Results.load(json_path)
    _assert_same(res, back)
    doc = json.loads(json_path.read_text())  # strict JSON: no NaN tokens
    assert doc["method"] == res.method and len(doc["modes"]) == res.n_modes
    assert doc["software"]["vgjax"] == vgjax.__version__
    assert not list(tmp_path.glob(".*"))


def test_joint_result_carries_standard_errors_and_diagnostics():
    _, two, joint = small_identification()
    assert two.modes.damping_std is None and joint.modes.damping_std is not None
    assert joint.diagnostics["converged"] and joint.diagnostics["rms_px"] == pytest.approx(0.1, rel=0.1)
    assert joint.X.shape == two.X.shape and joint.X0_std.shape == joint.X0.shape
    text = str(joint)
    assert "joint identification" in text and text.count("\n") == joint.n_modes + 1


def test_csv_has_the_modal_table(tmp_path):
    res = small_identification()[2]
    res.save_csv(tmp_path / "modes.csv")
    rows = list(csv.DictReader(open(tmp_path / "modes.csv")))
    assert len(rows) == res.n_modes
    for row, ref in zip(rows, res.table()):
        assert float(row["frequency_hz"]) == ref["frequency_hz"] and float(row["damping_std"]) == ref["damping_std"]
        assert row["emac"] == ""  # not defined for a joint fit: empty, not "nan"


def test_mismatched_or_corrupt_files_are_reported(tmp_path):
    _, two, joint = small_identification()
    two.save(tmp_path / "a")
    joint.save(tmp_path / "b")
    (tmp_path / "b.npz").replace(tmp_path / "a.npz")  # a.json now points at b's arrays
    with pytest.raises(FileFormatError, match="a.npz.*does not belong"):
        Results.load(tmp_path / "a.json")
    (tmp_path / "b.json").write_text((tmp_path / "b.json").read_text()[:200])
    with pytest.raises(FileFormatError, match="b.json"):
        Results.load(tmp_path / "b.json")
    with pytest.raises(FileFormatError, match="missing.json"):
        Results.load(tmp_path / "missing.json")
    with pytest.raises(InputError, match="does not exist"):
        joint.save(tmp_path / "no-such-folder" / "run.json")
    assert not list(tmp_path.glob(".*"))


def test_uff_round_trip_through_pyuff(tmp_path):
    pyuff = pytest.importorskip("pyuff")
    res = small_identification()[2]
    path = res.save_uff(tmp_path / "modes.uff")
    sets = pyuff.UFF(str(path)).read_sets()
    types = [s["type"] for s in sets]
    P = len(res.X0)
    assert types == [151, 164, 15] + [55] * res.n_modes + [58] * (3 * P)
    assert sets[1]["units_code"] == 5 and sets[1]["length"] == 1000.0
    np.testing.assert_allclose(np.c_[sets[2]["x"], sets[2]["y"], sets[2]["z"]], res.X0, rtol=1e-5, atol=1e-3)
    shapes = res.modes.normalized()
    for i, s in enumerate(sets[3:3 + res.n_modes]):
        lam = complex(s["eig"])
        f = abs(lam) / (2 * np.pi)
        assert f == pytest.approx(float(res.modes.frequency[i]), rel=1e-5)
        assert -lam.real / abs(lam) == pytest.approx(float(res.modes.damping[i]), rel=1e-4)
        np.testing.assert_allclose(np.c_[s["r1"], s["r2"], s["r3"]], shapes[i], atol=1e-5)
    D = res.displacement
    for k, s in enumerate(sets[3 + res.n_modes:]):
        p, a = divmod(k, 3)
        assert (s["rsp_node"], s["rsp_dir"]) == (p + 1, a + 1)
        np.testing.assert_allclose(s["data"], D[:, p, a], rtol=1e-5, atol=1e-4)
    binary = res.save_uff(tmp_path / "modes_b.uff", binary=True, time_histories=True)
    sb = pyuff.UFF(str(binary)).read_sets()
    np.testing.assert_array_equal(sb[-1]["data"], D[:, -1, 2])  # 58b keeps full precision


def test_uff_fixed_columns_read_without_pyuff(tmp_path):
    """A second reader: dataset 15 and 55 records parsed by their fixed columns (I-DEAS spec)."""
    res = small_identification()[2]
    lines = res.save_uff(tmp_path / "m.uff", time_histories=False).read_text().splitlines()
    blocks, i = [], 0
    while i < len(lines):
        assert lines[i] == "    -1"
        j = lines.index("    -1", i + 1)
        blocks.append(lines[i + 1:j])
        i = j + 1
    assert [int(b[0]) for b in blocks] == [151, 164, 15] + [55] * res.n_modes
    nodes = np.array([[float(line[40 + 13 * k:53 + 13 * k]) for k in range(3)] for line in blocks[2][1:]])
    np.testing.assert_allclose(nodes, res.X0, rtol=1e-5, atol=1e-3)
    b = blocks[3]
    assert all(len(line) <= 80 for line in b)
    model, analysis, data_ch, spec, dtype, ndv = (int(b[6][10 * k:10 * k + 10]) for k in range(6))
    assert (analysis, data_ch, spec, dtype, ndv) == (3, 2, 8, 5, 3)
    eig = complex(float(b[8][0:13]), float(b[8][13:26]))
    assert abs(eig) / (2 * np.pi) == pytest.approx(float(res.modes.frequency[0]), rel=1e-5)
    first = [float(b[10][13 * k:13 * k + 13]) for k in range(6)]
    np.testing.assert_allclose(first[0::2] + 1j * np.array(first[1::2]), res.modes.normalized()[0, 0], atol=1e-5)


def test_real_shapes_written_as_normal_modes(tmp_path):
    pyuff = pytest.importorskip("pyuff")
    res = small_identification()[2]
    real = Results(method="joint", modes=vgjax.Modes(frequency=res.modes.frequency, damping=res.modes.damping,
                                                      shapes=jnp.asarray(res.modes.normalized().real + 0j),
                                                      emac=res.modes.emac, mpc=res.modes.mpc), fs=res.fs, X0=res.X0)
    sets = pyuff.UFF(str(real.save_uff(tmp_path / "r.uff"))).read_sets()
    assert [s["type"] for s in sets] == [151, 164, 15] + [55] * res.n_modes  # no X: no time histories
    assert sets[3]["analysis_type"] == 2
    assert sets[3]["modal_damp_vis"] == pytest.approx(float(res.modes.damping[0]), rel=1e-4)


finite = st.floats(-1e6, 1e6, allow_nan=False)
maybe_nan = st.one_of(finite, st.just(float("nan")))


@settings(max_examples=25, deadline=None)
@given(n=st.integers(0, 3), P=st.integers(1, 4), T=st.integers(0, 5), with_std=st.booleans(),
       data=st.data())
def test_property_save_load_round_trip(tmp_path_factory, n, P, T, with_std, data):
    arr = lambda shape, elements=finite: data.draw(hnp.arrays(float, shape, elements=elements))  # noqa: E731
    shapes = arr((n, P, 3), maybe_nan) + 1j * arr((n, P, 3))
    std = (lambda: jnp.asarray(arr((n,), maybe_nan))) if with_std else (lambda: None)
    modes = vgjax.Modes(frequency=jnp.asarray(np.abs(arr((n,))) + 0.1), damping=jnp.asarray(arr((n,), maybe_nan)),
                        shapes=jnp.asarray(shapes), emac=jnp.asarray(arr((n,), maybe_nan)),
                        mpc=jnp.asarray(arr((n,))), frequency_std=std(), damping_std=std())
    res = Results(method=data.draw(st.sampled_from(["two-stage", "joint"])), modes=modes,
                  fs=data.draw(st.floats(1e-3, 1e5)), X0=arr((P, 3)), X=arr((T, P, 3), maybe_nan) if T else None,
                  times=np.arange(T) / 7.0 if T else None,
                  settings={"note": data.draw(st.text(max_size=10)), "value": data.draw(finite)})
    folder = tmp_path_factory.mktemp("rt")
    _assert_same(res, Results.load(res.save(folder / "r")[0]))


def test_bad_construction():
    res = small_identification()[2]
    with pytest.raises(InputError, match="method"):
        Results(method="ransac", modes=res.modes, fs=res.fs, X0=res.X0)
    with pytest.raises(InputError, match="X0"):
        Results(method="joint", modes=res.modes, fs=res.fs, X0=res.X0[:, :2])
    with pytest.raises(InputError, match="fs"):
        Results(method="joint", modes=res.modes, fs=0.0, X0=res.X0)

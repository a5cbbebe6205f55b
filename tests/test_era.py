import jax
import jax.numpy as jnp
import numpy as np
import pytest

import vgjax
from helpers import decay_signal


def test_noise_free_recovery():
    y, tr = decay_signal()
    m = vgjax.era(y, tr["fs"], 6)
    assert m.n_modes == 3
    np.testing.assert_allclose(np.asarray(m.frequency), tr["frequency"], rtol=1e-6)
    np.testing.assert_allclose(np.asarray(m.damping), tr["damping"], rtol=1e-6)
    assert np.all(np.diag(np.asarray(vgjax.mac(m.shapes, tr["shapes"]))) > 0.9999)
    # shapes are the modal amplitudes of the free decay, t = 0 at the first sample
    np.testing.assert_allclose(np.asarray(m.shapes), tr["shapes"], atol=1e-6)
    np.testing.assert_allclose(np.asarray(m.emac), 1.0, atol=1e-6)


def test_mpc_of_real_and_complex_shapes():
    y, tr = decay_signal()
    m = vgjax.era(y, tr["fs"], 6)
    assert np.all(np.asarray(m.mpc) < 1.0)  # the test shapes are complex
    t = np.arange(800) / 50.0
    real = np.asarray(vgjax.model.modal_response([2.0], [0.01], np.array([[1.0, -2.0, 0.5]]), t))
    assert float(vgjax.era(real, 50.0, 2).mpc[0]) == pytest.approx(1.0, abs=1e-9)


def test_single_channel_and_channel_shape():
    y, tr = decay_signal(n_channels=12)
    m1 = vgjax.era(y[:, 0], tr["fs"], 6)
    np.testing.assert_allclose(np.asarray(m1.frequency), tr["frequency"], rtol=1e-6)
    m3 = vgjax.era(y.reshape(-1, 4, 3), tr["fs"], 6)
    assert m3.shapes.shape == (3, 4, 3)


def test_noise_sorted_and_table():
    y, tr = decay_signal(noise=0.02)
    m = vgjax.era(y, tr["fs"], 20)
    f = np.asarray(m.frequency)
    assert np.all(np.diff(f) >= 0)
    assert "freq [Hz]" in m.table() and len(m.table().splitlines()) == m.n_modes + 1
    for ft in tr["frequency"]:
        assert np.min(np.abs(f - ft)) / ft < 2e-3


def test_grad_matches_finite_differences():
    y, tr = decay_signal(n_samples=400, n_channels=3, noise=0.01)
    y = jnp.asarray(y)

    def first(y, what):
        m = vgjax.era(y, tr["fs"], 6)
        return getattr(m, what)[0]

    direction = jnp.asarray(np.random.default_rng(3).standard_normal(y.shape))
    for what in ("frequency", "damping"):
        g = jax.grad(first)(y, what)
        assert np.isfinite(np.asarray(g)).all()
        h = 1e-5
        fd = (first(y + h * direction, what) - first(y - h * direction, what)) / (2 * h)
        assert float(jnp.vdot(g, direction)) == pytest.approx(float(fd), rel=1e-4)


def test_short_record_of_many_channels_takes_the_hankel_svd():
    """More Hankel rows than columns: ERA factors the Hankel matrix itself (``c`` columns)
    instead of its ``(r m)²`` Gram matrix; the same poles, shapes and noise estimate, and the
    gradient through the SVD is finite."""
    from vgjax import eigensystem

    y, tr = decay_signal(n_samples=200, n_channels=40, noise=0.01)
    r = 20
    assert r * 40 > 200 - r
    a, b = (eigensystem.realize(jnp.asarray(y), tr["fs"], (6, 10), r, direct=d) for d in (True, False))
    valid = np.asarray(a["valid"])
    np.testing.assert_array_equal(valid, np.asarray(b["valid"]))
    for key in ("frequency", "damping", "emac", "mpc"):
        np.testing.assert_allclose(np.asarray(a[key])[valid], np.asarray(b[key])[valid], rtol=1e-7, atol=1e-10)
    np.testing.assert_allclose(np.asarray(a["shapes"])[valid], np.asarray(b["shapes"])[valid], rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(float(a["noise_variance"]), float(b["noise_variance"]), rtol=1e-6)
    m = vgjax.era(y, tr["fs"], 6, block_rows=r)
    np.testing.assert_allclose(np.asarray(m.frequency), tr["frequency"], rtol=1e-3)
    g = jax.grad(lambda y: vgjax.era(y, tr["fs"], 6, block_rows=r).damping[0])(jnp.asarray(y))
    assert np.isfinite(np.asarray(g)).all()


def test_jit_of_era_core():
    y, tr = decay_signal(n_samples=300, n_channels=2)
    f = jax.jit(lambda y: vgjax.era(y, tr["fs"], 6).frequency)
    np.testing.assert_allclose(np.sort(np.asarray(f(jnp.asarray(y)))), tr["frequency"], rtol=1e-6)


def test_modes_pytree_and_select():
    y, tr = decay_signal()
    m = vgjax.era(y, tr["fs"], 6)
    leaves = jax.tree_util.tree_leaves(m)
    assert len(leaves) == 5
    sub = m.select([0, 2])
    assert sub.n_modes == 2 and float(sub.frequency[1]) == pytest.approx(tr["frequency"][2])
    back = vgjax.Modes.from_dict(m.to_dict())
    np.testing.assert_array_equal(np.asarray(back.shapes), np.asarray(m.shapes))


@pytest.mark.parametrize("kwargs, match", [
    ({"fs": 0.0}, "fs must be a positive number"),
    ({"fs": -1.0}, "fs must be a positive number"),
    ({"order": 1}, "order must be at least 2"),
    ({"order": 3.5}, "order must be a positive integer"),
    ({"order": 400}, "larger than the Hankel matrix allows"),
    ({"block_rows": 300}, "too short for block_rows=300"),
])
def test_bad_arguments(kwargs, match):
    y, tr = decay_signal(n_samples=500)
    args = {"y": y, "fs": tr["fs"], "order": 6} | kwargs
    with pytest.raises(vgjax.InputError, match=match):
        vgjax.era(**args)


def test_bad_samples():
    y, tr = decay_signal(n_samples=500)
    y[3, 1] = np.nan
    with pytest.raises(vgjax.InputError, match="y contains NaN"):
        vgjax.era(y, tr["fs"], 6)
    with pytest.raises(vgjax.InputError, match="time is not axis 0: pass y.T"):
        vgjax.era(np.zeros((6, 500)), 50.0, 4)
    with pytest.raises(vgjax.InputError, match=r"100 samples are too few for 54 channels .* a longer record$"):
        vgjax.era(np.zeros((100, 18, 3)), 150.0, 4)  # a short record of many channels: no transpose hint
    with pytest.raises(vgjax.InputError, match="at least 8 samples"):
        vgjax.era(np.zeros(5), 50.0, 2)
    with pytest.raises(vgjax.InputError, match="must be real"):
        vgjax.era(np.zeros(50, complex), 50.0, 2)


def test_pair_modes_by_frequency_and_shape():
    """A missed mode is unpaired, and an estimate that ran to another mode's frequency is
    not paired with that mode when its shape is a different one (the demo-table bug)."""
    truth = vgjax.simulate.antenna(duration=1.0).truth.modes
    assert vgjax.pair_modes(truth, truth).tolist() == [0, 1, 2, 3, 4]
    picked = truth.select(np.array([4, 2, 1]))  # modes 1 and 4 missed, order scrambled
    assert vgjax.pair_modes(picked, truth).tolist() == [-1, 2, 1, -1, 0]
    shapes = np.asarray(truth.shapes)
    ran_off = vgjax.Modes(frequency=np.array([1.07, 0.210001]), damping=np.array([0.0014, 0.003]),
                          shapes=shapes[[1, 3]], emac=np.ones(2), mpc=np.ones(2))  # mode 4's shape at 0.21 Hz
    assert vgjax.pair_modes(ran_off, truth).tolist() == [-1, 0, -1, -1, -1]
    assert vgjax.pair_modes(ran_off, truth.frequency).tolist() == [1, 0, -1, -1, -1]  # frequency alone
    lined_up = ran_off.take(vgjax.pair_modes(ran_off, truth))  # NaN where a reference mode is unpaired
    assert np.isnan(lined_up.frequency[[0, 2, 3, 4]]).all() and lined_up.frequency[1] == 1.07
    assert lined_up.shapes.shape == (5, *shapes.shape[1:]) and np.isnan(lined_up.shapes[0]).all()
    with pytest.raises(vgjax.InputError, match="trailing shape"):
        vgjax.pair_modes(ran_off, vgjax.Modes(frequency=np.ones(1), damping=np.zeros(1), shapes=np.ones((1, 3)),
                                              emac=np.ones(1), mpc=np.ones(1)))


def test_eigenvalues_by_order_groups_equal_one_eig_of_every_order():
    """The orders' eigenvalue problems, factored in groups at each group's largest order:
    the eigenvalues of ``eig`` of the zero-padded matrices, genuine eigenvectors, and the
    unit vectors ``eig`` gives the padding; orders in any sequence (grouped as ascending)."""
    from vgjax import eigensystem

    N = 13
    rng = np.random.default_rng(1)
    for orders in ((3, 4, 7, 8, 11, 13), (11, 3, 13, 7, 4, 8)):
        masks = (np.arange(N)[None, :] < np.asarray(orders)[:, None]).astype(float)
        A = rng.standard_normal((len(orders), N, N)) * masks[:, :, None] * masks[:, None, :]
        z, V = jax.jit(eigensystem._eig_by_order, static_argnums=1)(jnp.asarray(A), orders)
        z_all = np.linalg.eigvals(A)
        for k, n in enumerate(orders):
            np.testing.assert_allclose(np.sort_complex(np.asarray(z[k])), np.sort_complex(z_all[k]), atol=1e-12)
            np.testing.assert_allclose(A[k] @ np.asarray(V[k]), np.asarray(V[k]) * np.asarray(z[k])[None], atol=1e-12)
            genuine = np.abs(np.asarray(z[k])) > 0
            assert genuine.sum() == n and np.allclose(np.abs(np.asarray(V[k]))[n:, genuine], 0.0)
            np.testing.assert_array_equal(np.asarray(V[k])[:, ~genuine], np.eye(N)[:, n:])


def test_top_eigh_of_a_large_matrix_is_the_leading_part_of_eigh():
    """Only the k leading eigenpairs of a large symmetric matrix (a host LAPACK call on the
    CPU): the same values and vectors (up to sign) as the full decomposition, and its JVP."""
    from vgjax import linalg

    n, k = linalg.TOP_EIGH_MIN_SIZE, 24
    rng = np.random.default_rng(0)
    X = rng.standard_normal((n, 2 * n))
    A = jnp.asarray(X @ X.T / n + np.diag(np.linspace(0.0, 1.0, n)))
    w, V = jax.jit(linalg.top_eigh, static_argnums=1)(A, k)
    w_all, V_all = np.linalg.eigh(np.asarray(A))
    np.testing.assert_allclose(np.asarray(w), w_all[::-1][:k], rtol=1e-12)
    np.testing.assert_allclose(np.abs(np.sum(np.asarray(V) * V_all[:, ::-1][:, :k], axis=0)), 1.0, atol=1e-9)
    dA = rng.standard_normal((n, n))
    dA = jnp.asarray(dA + dA.T)
    _, (dw, _) = jax.jvp(lambda a: linalg.top_eigh(a, k), (A,), (dA,))
    _, (dw_all, _) = jax.jvp(jnp.linalg.eigh, (A,), (dA,))
    np.testing.assert_allclose(np.asarray(dw), np.asarray(dw_all)[::-1][:k], rtol=1e-9)


def test_entry_points_run_with_one_blas_thread_and_restore_the_setting(monkeypatch):
    """While a vgjax entry point runs in the main thread (nested, or raising), the BLAS
    libraries have one thread, and afterwards what they had; a call from another thread, also
    one that outlasts the main thread's, leaves them as they are; ``VGJAX_BLAS_THREADS=0``
    leaves them, a bad value is an error naming the variable; under ``jit`` tracers pass."""
    import threading

    from threadpoolctl import threadpool_info, threadpool_limits

    from vgjax import design, linalg

    def blas_threads():
        return sorted({i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"})

    seen = []

    @linalg.few_blas_threads
    def inner():
        seen.append(blas_threads())
        return jnp.ones(3) * 2.0

    @linalg.few_blas_threads
    def outer(fail=False):
        inner()
        seen.append(blas_threads())
        if fail:
            raise RuntimeError("failed inside")
        return {"x": jnp.zeros(2), "n": 3}

    entered, release = threading.Event(), threading.Event()

    @linalg.few_blas_threads
    def in_a_worker():
        seen.append(blas_threads())
        entered.set()
        release.wait(10)

    monkeypatch.delenv("VGJAX_BLAS_THREADS", raising=False)
    with threadpool_limits(2, user_api="blas"):  # a known setting to come back to
        before = blas_threads()
        assert before == [2]
        assert outer()["n"] == 3 and seen == [[1], [1]] and blas_threads() == before
        with pytest.raises(RuntimeError, match="failed inside"):
            outer(fail=True)
        assert blas_threads() == before
        seen.clear()
        worker = threading.Thread(target=in_a_worker)
        outer_result = []

        @linalg.few_blas_threads
        def main_while_worker_runs():
            worker.start()
            entered.wait(10)
            outer_result.append(blas_threads())

        main_while_worker_runs()  # the worker entered while the main thread had the limit, and outlasts it
        assert outer_result == [[1]] and blas_threads() == before
        release.set()
        worker.join(10)
        assert blas_threads() == before
        monkeypatch.setenv("VGJAX_BLAS_THREADS", "0")
        seen.clear()
        outer()
        assert seen == [before, before]
        monkeypatch.setenv("VGJAX_BLAS_THREADS", "many")
        with pytest.raises(vgjax.InputError, match="VGJAX_BLAS_THREADS"):
            inner()
        assert blas_threads() == before
    monkeypatch.delenv("VGJAX_BLAS_THREADS")
    assert float(jax.jit(linalg.few_blas_threads(lambda x: 2.0 * x))(1.5)) == 3.0
    for entry in (vgjax.identify, vgjax.stabilization, vgjax.era, vgjax.ssi_cov, vgjax.two_stage, vgjax.triangulate,
                  vgjax.refine, vgjax.refine_batch, vgjax.refine_signals, vgjax.crlb, vgjax.crlb_signals,
                  vgjax.block_bootstrap, vgjax.next_correlations, vgjax.tracking.track, design.bound,
                  design.optimize_cameras):
        assert hasattr(entry, "__wrapped__"), entry.__name__

"""The compiled kernel's own pieces: its branch-free sin/cos and atan2 against numpy,
batch-size independence of the SIMD layout, and its argument checks."""

from __future__ import annotations

import numpy as np
import pytest

from cmg_gym import kernel as K
from cmg_gym import layout as L
from cmg_gym import physics
from cmg_gym.config import SlewConfig

CFG = SlewConfig()
SC = CFG.spacecraft


def sincos_many(x: np.ndarray) -> np.ndarray:
    return np.array([K.sincos(float(v)) for v in x])


def test_sincos_matches_numpy_to_an_ulp_or_two() -> None:
    rng = np.random.default_rng(0)
    quarter = np.pi / 2
    x = np.concatenate(
        [
            rng.uniform(-10.0, 10.0, 2000),
            rng.uniform(-K._SINCOS_LIMIT, K._SINCOS_LIMIT, 2000),
            # around the quadrant boundaries, where the reduction switches polynomials
            np.arange(-40, 41) * quarter + rng.uniform(-1e-9, 1e-9, 81),
            np.arange(-40, 41) * quarter * (1 + 1e-16),
            [0.0, -0.0, np.pi / 4, -np.pi / 4, 3 * np.pi / 4],
        ]
    )
    sc = sincos_many(x)
    assert np.max(np.abs(sc[:, 0] - np.sin(x))) <= 2.3e-16
    assert np.max(np.abs(sc[:, 1] - np.cos(x))) <= 2.3e-16
    # small angles keep their relative accuracy (sin x ~ x)
    tiny = np.logspace(-300, -3, 200) * rng.choice([-1, 1], 200)
    sct = sincos_many(tiny)
    np.testing.assert_allclose(sct[:, 0], np.sin(tiny), rtol=2.3e-16, atol=0)
    np.testing.assert_array_equal(sct[:1, 1], [1.0])


def test_non_finite_values_propagate() -> None:
    assert all(np.isnan(K.sincos(np.nan)))
    for y, x in ((np.nan, 1.0), (1.0, np.nan), (0.0, np.nan), (np.nan, np.nan)):
        assert np.isnan(K.atan2_nonneg(y, x))
    # a NaN attitude shows in the error angle and the reward; an inf gimbal angle goes
    # to libm (beyond the fast reduction) and gives NaN momentum
    x, _, qt, time = _batch(3)
    x[0, 1] = np.nan
    x[2, L.SIGMA.start] = np.inf
    y, _ = K.measure(x, qt, time, model=CFG.kernel_model)
    assert np.isnan(y[0, L.ERR_ANGLE]) and np.isnan(y[0, L.REWARD])
    assert np.all(np.isfinite(y[1]))
    assert np.isnan(y[2, L.CMG_H]).all() and np.isnan(y[2, L.MEASURE])


def test_atan2_nonneg_matches_numpy() -> None:
    rng = np.random.default_rng(1)
    y = np.concatenate([rng.uniform(0, 1, 3000), [0.0, 1.0, 1.0, 1e-300, 0.5, 1.0]])
    x = np.concatenate([rng.uniform(0, 1, 3000), [1.0, 0.0, 1.0, 1.0, 0.5 * (1 + 1e-16), 1e-300]])
    got = np.array([K.atan2_nonneg(float(a), float(b)) for a, b in zip(y, x, strict=True)])
    np.testing.assert_allclose(got, np.arctan2(y, x), rtol=4.5e-16, atol=0)
    # near zero, where the attitude error angle needs its digits
    small = np.logspace(-12, -1, 100)
    got = np.array([K.atan2_nonneg(float(a), 1.0) for a in small])
    np.testing.assert_allclose(got, np.arctan(small), rtol=2.3e-16, atol=0)


def _batch(n: int, seed: int = 3) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    qt = rng.normal(size=(n, 4))
    qt /= np.linalg.norm(qt, axis=1, keepdims=True)
    x = np.concatenate([q, rng.normal(0, 0.02, (n, 3)), rng.uniform(-7, 7, (n, 4))], axis=1)
    actions = rng.uniform(-1.3, 1.3, (n, 4))
    time = rng.uniform(0, 250, n)
    return x, actions, qt, time


def _step(x, actions, qt, time):
    return K.step(x, actions, qt, time, model=CFG.kernel_model)


@pytest.mark.parametrize("n", [5, 64, 67, 300])
def test_results_do_not_depend_on_batch_size_or_position(n: int) -> None:
    """Each env runs in a SIMD lane next to other envs (or padding); its result must be
    the one it gets alone, to the bit, on the serial and the threaded path alike."""
    x, actions, qt, time = _batch(n)
    x_new, y, obs = _step(x, actions, qt, time)
    for i in (0, 1, n // 2, n - 1):
        xi, yi, oi = _step(x[i : i + 1], actions[i : i + 1], qt[i : i + 1], time[i : i + 1])
        np.testing.assert_array_equal(yi[0], y[i])
        np.testing.assert_array_equal(oi[0], obs[i])
        np.testing.assert_array_equal(xi[0], x_new[i])
    np.testing.assert_array_equal(x_new, y[:, : L.STATE_SIZE])


def test_float32_and_float64_actions_agree() -> None:
    x, actions, qt, time = _batch(9)
    a32 = actions.astype(np.float32)
    _, y32, _ = _step(x, a32, qt, time)
    _, y64, _ = _step(x, a32.astype(np.float64), qt, time)
    np.testing.assert_array_equal(y32, y64)


def test_gimbal_angles_beyond_the_fast_reduction_fall_back_to_libm() -> None:
    x, _, qt, time = _batch(6)
    x[:, L.SIGMA] = [[3.0e6, -1.0, 2.0e7, 0.5]] * 6
    x[3, L.SIGMA] = [0.1, 0.2, 0.3, 0.4]  # a small-angle env in the same SIMD group
    y, _ = K.measure(x, qt, time, model=CFG.kernel_model)
    h = physics.cmg_momentum(x[:, L.SIGMA], CFG.cluster)
    np.testing.assert_allclose(y[:, L.CMG_H], h, rtol=0, atol=1e-12 * CFG.cluster.wheel_momentum)
    m = physics.singularity_measure(x[:, L.SIGMA], CFG.cluster.pyramid_angle)
    np.testing.assert_allclose(y[:, L.MEASURE], m, rtol=0, atol=1e-13)


def test_nan_action_raises_without_touching_the_state() -> None:
    x, actions, qt, time = _batch(70)
    before = x.copy()
    actions[41, 2] = np.nan
    with pytest.raises(ValueError, match="row 41"):
        _step(x, actions, qt, time)
    np.testing.assert_array_equal(x, before)
    with pytest.raises(ValueError, match="finite"):
        _step(x[:1], np.array([[0.0, np.inf, 0.0, 0.0]]), qt[:1], time[:1])


def test_shape_and_argument_errors_name_the_problem() -> None:
    x, actions, qt, time = _batch(4)
    model = CFG.kernel_model
    with pytest.raises(ValueError, match=r"actions \(3, 4\)"):
        K.step(x, actions[:3], qt, time, model=model)
    with pytest.raises(ValueError, match=r"time \(5,\)"):
        K.step(x, actions, qt, np.zeros(5), model=model)
    with pytest.raises(ValueError, match="substeps"):
        K.KernelModel(0, model.params, model.phys)
    with pytest.raises(ValueError, match=r"model.phys \(2, 21\)"):
        K.step(x, actions, qt, time, model=model.with_phys(np.repeat(model.phys, 2, axis=0)))
    with pytest.raises(ValueError, match=r"torque \(4, 2\)"):
        K.step(x, actions, qt, time, model=model, torque=np.zeros((4, 2)))
    with pytest.raises(ValueError, match="out"):
        K.step(x, actions, qt, time, model=model, out=x)
    with pytest.raises(ValueError, match=r"x \(4, 10\)"):
        K.measure(x[:, :10], qt, time, model=model)


_FRESH_BUILD = """
import sys
import numpy as np
sys.path.insert(0, {root!r})
from tests.test_kernel import _batch, _step
x, actions, qt, time = _batch(300)
single = np.array([_step(x[i:i+1], actions[i:i+1], qt[i:i+1], time[i:i+1])[1][0] for i in (0, 299)])
np.save({out!r}, np.concatenate([_step(x, actions, qt, time)[1], single]))
"""


@pytest.mark.slow
def test_a_fresh_compilation_gives_the_same_bits(tmp_path) -> None:
    """numba caches compiled code; a build from scratch (another machine, a cleared cache)
    must give the same results as the cached one, on the serial and threaded paths."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = str(Path(__file__).resolve().parents[1])
    out = str(tmp_path / "fresh.npy")
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba-cache")}
    script = _FRESH_BUILD.format(root=root, out=out)
    subprocess.run([sys.executable, "-c", script], check=True, env=env, timeout=600)
    fresh = np.load(out)
    x, actions, qt, time = _batch(300)
    single = [_step(x[i : i + 1], actions[i : i + 1], qt[i : i + 1], time[i : i + 1])[1][0]
              for i in (0, 299)]  # fmt: skip
    np.testing.assert_array_equal(fresh, np.concatenate([_step(x, actions, qt, time)[1], single]))


def _drive(chooser: K.VariantChooser, cost: dict[bool, float], calls: int) -> list[bool]:
    """Feed the chooser ``calls`` decisions with fixed per-env costs; return its picks."""
    picks = []
    key = (11, 2)
    for _ in range(calls):
        threaded, probe = chooser.choose(key)
        chooser.total_time += cost[threaded]
        chooser.probe_time += cost[threaded] if probe else 0.0
        chooser.record(threaded, key, cost[threaded])
        picks.append(threaded)
    return picks


def test_variant_chooser_follows_the_faster_variant_and_probes_the_other() -> None:
    c = K.VariantChooser()
    picks = _drive(c, {True: 1.0, False: 2.0}, 2000)
    # warm-up: threads until three timed calls (the first is not timed), then serial
    assert picks[:8] == [True] * 4 + [False] * 4
    steady = picks[8:]
    assert sum(steady) > 0.99 * len(steady)  # threads, the faster
    assert not all(steady)  # with probe bursts of the serial kernel
    # when threads stall, the chooser moves to the serial kernel
    picks = _drive(c, {True: 50.0, False: 2.0}, 3000)
    assert sum(picks[-1000:]) < 20
    # and probes of the stalled variant stay within the time budget
    assert c.probe_time <= 2 * c.PROBE_BUDGET * c.total_time
    # when the stall ends, a probe notices and threads come back
    picks = _drive(c, {True: 1.0, False: 2.0}, 5000)
    assert sum(picks[-1000:]) >= 1000 - 2 * c.PROBE_LENGTH

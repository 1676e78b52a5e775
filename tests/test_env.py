"""CMGSlew-v0 and its batched twin: Gymnasium's checker, the public contracts of the README,
determinism, bad input, rendering, and single == batched."""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode

import cmg_gym  # noqa: F401
from cmg_gym import physics
from cmg_gym.params import Maneuver

INFO_KEYS = (
    "time",
    "quaternion",
    "omega",
    "gimbal_angles",
    "gimbal_rates",
    "cmg_momentum",
    "total_momentum_inertial",
    "singularity_measure",
    "attitude_error_deg",
    "reward_terms",
)


def _rollout(env: gym.Env, seed: int, steps: int, action_seed: int = 0) -> list[tuple]:
    rng = np.random.default_rng(action_seed)
    obs, info = env.reset(seed=seed)
    out = [(obs.copy(), 0.0, info["quaternion"].copy())]
    for _ in range(steps):
        obs, r, term, trunc, info = env.step(rng.uniform(-1, 1, 4).astype(np.float32))
        out.append((obs.copy(), r, info["quaternion"].copy()))
        if term or trunc:
            break
    return out


@pytest.mark.parametrize("scenario", ["paper", "paper_yaw_offset", "random"])
def test_check_env_passes_without_warnings(scenario: str) -> None:
    env = gym.make("CMGSlew-v0", scenario=scenario)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped, skip_render_check=True)
    assert [str(w.message) for w in caught] == []


def test_rgb_array_render_frame() -> None:
    env = gym.make("CMGSlew-v0", render_mode="rgb_array")
    env.reset(seed=0)
    env.step(env.action_space.sample())
    frame = env.render()
    assert frame.dtype == np.uint8
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.shape[0] > 100
    assert frame.std() > 0  # something was drawn
    with warnings.catch_warnings(record=True):
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    env.close()


def test_paper_scenario_starts_exactly_at_the_paper_state() -> None:
    env = gym.make("CMGSlew-v0")
    obs, info = env.reset(seed=1)
    m = Maneuver.paper()
    np.testing.assert_allclose(info["quaternion"], m.initial_attitude, atol=1e-15)
    np.testing.assert_allclose(env.unwrapped.target_quaternion, m.target_attitude, atol=1e-15)
    np.testing.assert_array_equal(info["gimbal_angles"], np.zeros(4))
    np.testing.assert_array_equal(info["omega"], np.zeros(3))
    np.testing.assert_allclose(info["total_momentum_inertial"], 0.0, atol=1e-12)
    assert info["attitude_error_deg"] == pytest.approx(150.0, abs=1e-9)
    assert info["singularity_measure"] == pytest.approx(0.9330127018922193, rel=1e-12)
    assert set(INFO_KEYS) <= set(info)
    assert env.observation_space.contains(obs)


def test_info_keys_and_physical_values_after_step() -> None:
    env = gym.make("CMGSlew-v0")
    env.reset(seed=0)
    a = np.array([0.5, -0.25, 2.0, -3.0], dtype=np.float32)  # last two out of range: clipped
    _, reward, _, _, info = env.step(a)
    assert set(INFO_KEYS) <= set(info)
    u = env.unwrapped
    np.testing.assert_allclose(info["gimbal_rates"], np.clip(a, -1, 1) * u.max_gimbal_rate)
    np.testing.assert_allclose(info["gimbal_angles"], info["gimbal_rates"] * u.dt, atol=1e-15)
    assert info["time"] == pytest.approx(u.dt)
    np.testing.assert_allclose(
        info["cmg_momentum"], physics.cmg_momentum(info["gimbal_angles"], u.config.cluster)
    )
    err = math.degrees(physics.attitude_error_angle(info["quaternion"], u.target_quaternion))
    assert info["attitude_error_deg"] == pytest.approx(err, abs=1e-9)
    assert reward == pytest.approx(sum(info["reward_terms"].values()), abs=1e-12)
    assert set(info["reward_terms"]) == {"attitude", "singularity", "effort", "body_rate"}


def test_reward_terms_follow_their_documented_formulas() -> None:
    env = gym.make("CMGSlew-v0", singularity_threshold=0.95, effort_weight=0.2)
    env.reset(seed=0)
    a = np.array([0.5, -0.5, 0.5, -0.5], dtype=np.float32)
    _, _, _, _, info = env.step(a)
    terms = info["reward_terms"]
    theta = math.radians(info["attitude_error_deg"])
    assert terms["attitude"] == pytest.approx(-theta / math.pi)
    m = info["singularity_measure"]
    assert terms["singularity"] == pytest.approx(-0.5 * max(0.0, 1 - m / 0.95))
    assert terms["effort"] == pytest.approx(-0.2 * float(np.mean(a.astype(float) ** 2)))
    w = np.linalg.norm(info["omega"])
    assert terms["body_rate"] == pytest.approx(-0.1 * w / 0.05)


def test_reset_options_set_the_state_exactly() -> None:
    env = gym.make("CMGSlew-v0", scenario="random")
    q = physics.euler321_to_quaternion(np.array([0.1, 0.2, 0.3]))
    qt = physics.euler321_to_quaternion(np.array([-0.4, 0.0, 0.5]))
    opts = {
        "quaternion": q,
        "omega": [0.001, -0.002, 0.003],
        "gimbal_angles": [0.1, 0.2, -0.3, 0.4],
        "target_quaternion": qt,
    }
    obs, info = env.reset(seed=3, options=opts)
    np.testing.assert_allclose(info["quaternion"], q, atol=1e-15)
    np.testing.assert_allclose(info["omega"], opts["omega"])
    np.testing.assert_allclose(info["gimbal_angles"], opts["gimbal_angles"])
    np.testing.assert_allclose(env.unwrapped.target_quaternion, qt)
    np.testing.assert_allclose(obs[0:4], physics.error_quaternion(q, qt), atol=1e-7)
    np.testing.assert_allclose(np.arctan2(obs[7:11], obs[11:15]), opts["gimbal_angles"], atol=1e-6)


@pytest.mark.parametrize(
    "options",
    [
        {"quaternion": [1, 1, 0, 0]},
        {"omega": [0.0, 0.0]},
        {"gimbal_angles": [0, 0, float("nan"), 0]},
        {"yaw": 0.3},
    ],
)
def test_bad_reset_options_raise_and_name_the_key(options: dict) -> None:
    env = gym.make("CMGSlew-v0")
    env.reset(seed=0)
    with pytest.raises(
        ValueError, match=next(iter(options)) if "yaw" not in options else "unknown"
    ):
        env.reset(options=options)


def test_bad_actions_raise_and_leave_state_untouched() -> None:
    env = gym.make("CMGSlew-v0")
    env.reset(seed=0)
    _, _, _, _, before = env.step(np.full(4, 0.3, dtype=np.float32))
    for bad in (
        np.array([0.1, np.nan, 0, 0]),
        np.array([np.inf, 0, 0, 0]),
        np.zeros(3),
        np.zeros((1, 4)),
        ["a", 0, 0, 0],
    ):
        with pytest.raises(ValueError, match="action"):
            env.step(bad)
    _, _, _, _, after = env.step(np.zeros(4, dtype=np.float32))
    assert after["time"] == pytest.approx(before["time"] + env.unwrapped.dt)
    np.testing.assert_allclose(after["gimbal_angles"], before["gimbal_angles"])


def test_any_numeric_action_layout_steps_like_a_float_array() -> None:
    """Lists, ints, read-only broadcasts and strided views give the same step as the
    equivalent float64 array."""
    ref = np.array([0.5, -0.25, 0.0, 1.0])
    variants = (
        ref.tolist(),
        np.broadcast_to(ref, (4,)),  # read-only
        np.stack([ref, ref], axis=1)[:, 0],  # strided view
    )
    env = gym.make("CMGSlew-v0")
    env.reset(seed=0)
    expected = env.step(ref)[0]
    for action in variants:
        env.reset(seed=0)
        np.testing.assert_array_equal(env.step(action)[0], expected)
    env.reset(seed=0)
    expected = env.step(np.array([1.0, 0.0, -1.0, 0.0]))[0]
    env.reset(seed=0)
    np.testing.assert_array_equal(env.step(np.array([1, 0, -1, 0]))[0], expected)


def test_bad_constructor_arguments_name_the_argument() -> None:
    for kwargs, name in (
        ({"dt": 0.0}, "dt"),
        ({"horizon": -1.0}, "horizon"),
        ({"scenario": "nope"}, "scenario"),
        ({"substeps": 0}, "substeps"),
        ({"attitude_weight": float("nan")}, "attitude_weight"),
    ):
        with pytest.raises(ValueError, match=name):
            gym.make("CMGSlew-v0", **kwargs)
    # Gymnasium's registry warns about an unknown render mode before the env rejects it.
    with (
        pytest.warns(UserWarning, match="render_mode"),
        pytest.raises(ValueError, match="render_mode"),
    ):
        gym.make("CMGSlew-v0", render_mode="ascii")


def test_same_seed_gives_bit_identical_episodes() -> None:
    for scenario in ("paper_yaw_offset", "random"):
        a = _rollout(gym.make("CMGSlew-v0", scenario=scenario), seed=11, steps=50)
        b = _rollout(gym.make("CMGSlew-v0", scenario=scenario), seed=11, steps=50)
        for (oa, ra, qa), (ob, rb, qb) in zip(a, b, strict=True):
            assert np.array_equal(oa, ob) and ra == rb and np.array_equal(qa, qb)
        c = _rollout(gym.make("CMGSlew-v0", scenario=scenario), seed=12, steps=1)
        assert not np.array_equal(a[0][0], c[0][0])


def test_truncation_at_horizon_and_success_flag() -> None:
    env = gym.make("CMGSlew-v0", horizon=5.0, dt=0.5)
    q = Maneuver.paper().target_attitude
    env.reset(seed=0, options={"quaternion": q})  # already on target, at rest
    for k in range(10):
        _, _, term, trunc, info = env.step(np.zeros(4, dtype=np.float32))
        assert not term
        if k < 9:
            assert not trunc and "is_success" not in info
    assert trunc and info["is_success"] is True
    env.reset(seed=0)
    for _ in range(10):
        *_, info = env.step(np.zeros(4, dtype=np.float32))
    assert info["is_success"] is False


def test_optional_termination_on_singularity() -> None:
    env = gym.make("CMGSlew-v0", terminate_on_singularity=0.2, singularity_penalty=7.0)
    # Saturation along the pyramid axis is singular: drive all gimbals toward +90 deg.
    env.reset(seed=0)
    for _ in range(40):
        _, r, term, trunc, info = env.step(np.full(4, 0.5, dtype=np.float32))
        if term:
            break
    assert term and not trunc
    assert info["singularity_measure"] < 0.2
    assert info["reward_terms"]["termination"] == -7.0
    assert r == pytest.approx(sum(info["reward_terms"].values()))
    assert info["is_success"] is False


def test_observation_decodes_to_the_state() -> None:
    from cmg_gym.config import decode_observation

    env = gym.make("CMGSlew-v0", scenario="random")
    obs, info = env.reset(seed=5)
    for _ in range(7):
        obs, *_, info = env.step(env.action_space.sample() * 0.1)
    d = decode_observation(obs)
    np.testing.assert_allclose(d["omega"], info["omega"], rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(
        np.mod(d["gimbal_angles"] - info["gimbal_angles"] + np.pi, 2 * np.pi) - np.pi, 0, atol=1e-6
    )
    assert d["time"] == pytest.approx(info["time"])
    assert d["time_left"] == pytest.approx(env.unwrapped.config.horizon - info["time"])
    assert d["singularity_measure"] == pytest.approx(info["singularity_measure"], rel=1e-6)


# -- the batched twin --------------------------------------------------------


@pytest.mark.parametrize("scenario", ["paper_yaw_offset", "random"])
def test_vector_env_equals_single_envs_with_matching_seeds(scenario: str) -> None:
    n, steps, seed = 4, 30, 100
    horizon = 10.0  # 20 steps: the comparison crosses an autoreset
    venv = gym.make_vec("CMGSlew-v0", num_envs=n, scenario=scenario, horizon=horizon)
    assert venv.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, size=(steps, n, 4)).astype(np.float32)
    vobs, vinfo = venv.reset(seed=seed)
    singles = [gym.make("CMGSlew-v0", scenario=scenario, horizon=horizon) for _ in range(n)]
    sobs = [e.reset(seed=seed + i)[0] for i, e in enumerate(singles)]
    np.testing.assert_array_equal(vobs, np.array(sobs))
    done_prev = np.zeros(n, dtype=bool)
    for t in range(steps):
        vobs, vrew, vterm, vtrunc, vinfo = venv.step(actions[t])
        for i, e in enumerate(singles):
            if done_prev[i]:
                o, info = e.reset()
                r, term, trunc = 0.0, False, False
            else:
                o, r, term, trunc, info = e.step(actions[t, i])
            np.testing.assert_array_equal(vobs[i], o)
            assert vrew[i] == r and vterm[i] == term and vtrunc[i] == trunc
            np.testing.assert_array_equal(vinfo["quaternion"][i], info["quaternion"])
            for k, v in info["reward_terms"].items():
                assert vinfo["reward_terms"][k][i] == v
            if "is_success" in info:
                assert vinfo["_is_success"][i] and vinfo["is_success"][i] == info["is_success"]
        done_prev = vterm | vtrunc


def test_vector_env_same_step_autoreset_reports_final_observation() -> None:
    venv = gym.make_vec(
        "CMGSlew-v0", num_envs=2, horizon=1.0, autoreset_mode=AutoresetMode.SAME_STEP
    )
    venv.reset(seed=0)
    venv.step(np.zeros((2, 4), dtype=np.float32))
    obs, _, _, trunc, info = venv.step(np.full((2, 4), 0.5, dtype=np.float32))
    assert trunc.all() and info["_final_obs"].all()
    assert obs[0, 16] == 0.0  # the new episode's first observation
    assert info["final_obs"][0, 16] == pytest.approx(1.0)
    assert "is_success" in info["final_info"]


def test_vector_env_bad_actions_raise_and_leave_state_untouched() -> None:
    venv = gym.make_vec("CMGSlew-v0", num_envs=3)
    venv.reset(seed=0)
    _, _, _, _, before = venv.step(np.full((3, 4), 0.2, dtype=np.float32))
    bad = np.zeros((3, 4))
    bad[1, 2] = np.nan
    for b in (bad, np.zeros((2, 4)), np.zeros(4)):
        with pytest.raises(ValueError, match="action"):
            venv.step(b)
    _, _, _, _, after = venv.step(np.zeros((3, 4), dtype=np.float32))
    np.testing.assert_allclose(after["time"], before["time"] + 0.5)
    np.testing.assert_allclose(after["gimbal_angles"], before["gimbal_angles"])


def test_vector_env_infos_are_not_rewritten_by_later_steps() -> None:
    venv = gym.make_vec("CMGSlew-v0", num_envs=2, horizon=1.0)
    obs0, info0 = venv.reset(seed=0)
    keep_obs, keep_q = obs0.copy(), info0["quaternion"].copy()
    for _ in range(4):  # crosses autoresets
        venv.step(np.full((2, 4), 0.7, dtype=np.float32))
    np.testing.assert_array_equal(obs0, keep_obs)
    np.testing.assert_array_equal(info0["quaternion"], keep_q)


def test_vector_env_reset_mask_resets_only_the_masked_envs() -> None:
    venv = gym.make_vec("CMGSlew-v0", num_envs=4, scenario="paper_yaw_offset")
    obs0, _ = venv.reset(seed=0)
    for _ in range(3):
        obs, _, _, _, info = venv.step(np.full((4, 4), 0.3, dtype=np.float32))
    mask = np.array([False, True, False, True])
    obs2, info2 = venv.reset(options={"reset_mask": mask})
    np.testing.assert_array_equal(obs2[~mask], obs[~mask])
    np.testing.assert_array_equal(info2["time"], [1.5, 0.0, 1.5, 0.0])
    np.testing.assert_array_equal(info2["gimbal_angles"][mask], 0.0)
    # an all-False mask changes nothing; a mask of the wrong shape is refused
    obs3, _ = venv.reset(options={"reset_mask": np.zeros(4, dtype=bool)})
    np.testing.assert_array_equal(obs3, obs2)
    with pytest.raises(ValueError, match="reset_mask"):
        venv.reset(options={"reset_mask": np.ones(3, dtype=bool)})
    # stepping on continues from the kept states
    obs4, _, _, _, info4 = venv.step(np.zeros((4, 4), dtype=np.float32))
    np.testing.assert_array_equal(info4["time"], [2.0, 0.5, 2.0, 0.5])

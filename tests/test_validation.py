"""Bad input is refused with a ValueError naming the argument, before any state changes:
an env that saw the bad call behaves bit for bit like one that never did."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import cmg_gym  # noqa: F401
from cmg_gym.params import ASTREX_INERTIA, CMGCluster, Spacecraft


def _same(a: tuple, b: tuple) -> None:
    np.testing.assert_array_equal(a[0], b[0])
    for key in ("quaternion", "omega", "gimbal_angles"):
        np.testing.assert_array_equal(a[-1][key], b[-1][key])


BAD_RESET = [
    ({"options": {"omega": ["a", "b", "c"]}}, r"options\['omega'\]: expected real numbers"),
    ({"options": ["quaternion"]}, "reset options: expected a dict"),
    ({"options": 5}, "reset options: expected a dict"),
    ({"options": {"yaw": 0.3}}, "unknown keys"),
    ({"options": {"omega": [0, 0]}}, r"options\['omega'\]: expected shape"),
    ({"options": {"omega": [30.0, 0, 0]}}, r"options\['omega'\].*integrator resolves"),
    ({"options": {"omega": [0, 0, 1j]}}, r"options\['omega'\]: expected real numbers"),
    ({"options": {"gimbal_angles": [True, False, True, False]}}, "gimbal_angles"),
    ({"options": {"quaternion": [1, 1, 0, 0]}}, "unit norm"),
    ({"options": {"target_quaternion": [1, 0, 0, float("nan")]}}, "finite"),
    ({"seed": 99, "options": {"omega": "fast"}}, r"options\['omega'\]"),
    ({"seed": -1}, "seed"),
    ({"seed": "7"}, "seed"),
    ({"seed": 1.5}, "seed"),
]


@pytest.mark.parametrize("scenario", ["paper_yaw_offset", "random"])
@pytest.mark.parametrize("call, match", BAD_RESET)
def test_rejected_reset_leaves_the_env_as_it_was(scenario: str, call: dict, match: str) -> None:
    a, b = gym.make("CMGSlew-v0", scenario=scenario), gym.make("CMGSlew-v0", scenario=scenario)
    a.reset(seed=0)
    b.reset(seed=0)
    with pytest.raises(ValueError, match=match):
        a.reset(**call)
    # the generator was neither reseeded nor drawn from: the next episodes agree
    _same(a.reset(), b.reset())
    action = np.full(4, 0.3, dtype=np.float32)
    _same(a.step(action), b.step(action))


BAD_VECTOR_RESET = [
    ({"options": {"omega": np.zeros((2, 3))}}, r"options\['omega'\]: expected shape"),
    ({"options": {"omega": np.zeros((9, 3))}}, r"options\['omega'\]: expected shape"),
    ({"options": {"reset_mask": np.ones(7, dtype=bool)}}, "reset_mask"),
    ({"options": {"reset_mask": [1, 0, 1, 0, 1, 0, 1, 0]}}, "reset_mask"),
    ({"seed": 99, "options": {"reset_mask": np.ones(8, dtype=bool), "omega": "x"}}, "omega"),
    ({"seed": [1, 2, 3]}, "seed"),
    ({"seed": [1, 2, 3, 4, 5, 6, 7, -8]}, r"seed\[7\]"),
]


@pytest.mark.parametrize("call, match", BAD_VECTOR_RESET)
def test_rejected_vector_reset_leaves_the_env_as_it_was(call: dict, match: str) -> None:
    a = gym.make_vec("CMGSlew-v0", num_envs=8, scenario="random")
    b = gym.make_vec("CMGSlew-v0", num_envs=8, scenario="random")
    a.reset(seed=0)
    b.reset(seed=0)
    with pytest.raises(ValueError, match=match):
        a.reset(**call)
    _same(a.reset(), b.reset())
    mask = {"reset_mask": np.array([True, False] * 4)}
    _same(a.reset(options=mask), b.reset(options=mask))


@pytest.mark.parametrize(
    "action, match",
    [
        (["0.5", "-1e9", "1", "0"], "real numbers"),
        (np.array([0.5, 0, 0, 1j]), "real numbers"),
        (np.array([True, False, True, False]), "real numbers"),
        ([0.1, 0.2, 0.3], "shape"),
        ([0.1, float("nan"), 0, 0], "finite"),
        (np.array([np.inf, 0, 0, 0], dtype=np.float32), "finite"),
        ([None, 0, 0, 0], "real numbers"),
    ],
)
def test_bad_actions_are_refused_and_the_state_kept(action: object, match: str) -> None:
    a, b = gym.make("CMGSlew-v0", scenario="random"), gym.make("CMGSlew-v0", scenario="random")
    a.reset(seed=3)
    b.reset(seed=3)
    with pytest.raises(ValueError, match=match):
        a.step(action)
    good = np.array([0.5, -1.0, 1.0, 0.0], dtype=np.float32)
    _same(a.step(good), b.step(good))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"dt": True}, "dt"),
        ({"substeps": 10**9}, "substeps"),
        ({"substeps": 2.0}, "substeps"),
        ({"terminate_on_singularity": 5}, "terminate_on_singularity"),
        (
            {"max_yaw_offset_deg": 200},
            r"max_yaw_offset_deg: must lie in \[0, 180\] deg, got 200 deg",
        ),
        ({"scenario": ["paper"]}, "scenario"),
        ({"random_min_measure": "x"}, "random_min_measure"),
        ({"horizon": "200"}, "horizon"),
        ({"dt": 100.0}, "dt"),
        ({"cluster": "ASTREX"}, "cluster"),
        ({"spacecraft": np.eye(3)}, "spacecraft"),
        ({"no_such_argument": 1}, "no_such_argument"),
        ({"sensing": {"attitude_noise_deg": -1}}, "sensing.attitude_noise_deg"),
        ({"fault": {"probability": 2}}, "fault.probability"),
        ({"actuator": "slow"}, "actuator"),
    ],
)
def test_bad_constructor_arguments_name_the_argument(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        gym.make("CMGSlew-v0", **kwargs)
    with pytest.raises(ValueError, match=match):
        gym.make_vec("CMGSlew-v0", num_envs=2, **kwargs)


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: CMGCluster(wheel_momentum=True), "wheel_momentum"),
        (lambda: CMGCluster(max_gimbal_rate=1e6), "max_gimbal_rate"),
        (lambda: CMGCluster(wheel_momentum=1e9), "wheel_momentum"),
        (lambda: Spacecraft(1e-6 * np.array(ASTREX_INERTIA)), "inertia"),
        (lambda: Spacecraft(np.diag([1.0, 1.0, 10.0])), "triangle inequality"),
    ],
)
def test_models_whose_dynamics_cannot_stay_finite_are_refused(make, match: str) -> None:
    """Each of these ran, then filled every later observation with NaN; now the
    parameter set or the env refuses it, naming the value and the bound."""
    with pytest.raises(ValueError, match=match):
        model = make()
        key = "cluster" if isinstance(model, CMGCluster) else "spacecraft"
        gym.make("CMGSlew-v0", **{key: model})


def test_numpy_scalars_are_accepted_where_python_numbers_are() -> None:
    env = gym.make(
        "CMGSlew-v0",
        dt=np.float32(0.5),
        horizon=np.int64(20),
        cluster=CMGCluster(wheel_momentum=np.float32(500.0)),
    )
    env.reset(seed=0)
    env.step(np.zeros(4, dtype=np.float32))
    assert env.unwrapped.config.dt == 0.5 and isinstance(env.unwrapped.config.dt, float)

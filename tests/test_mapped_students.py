"""Students that act through an action map, and RL over a mixture of tasks: the map's
inverse, behaviour cloning in the student's units, DAgger's learner acting through the
map, and ``MixtureVecEnv`` (each sub-env the single env of its task, seeded as one
``SB3VecEnv`` would seed it), with the config errors that guard them.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3.common.policies import ActorCriticPolicy

from training.agents.action_map import ActionMap
from training.agents.loading import acting_env
from training.learning.imitation import (
    LearnerPolicy,
    action_error,
    agent_labels,
    behaviour_cloning,
    expert_labeller,
    normalization_of,
    rollout,
)
from training.learning.train import TrainSpec, make_env
from training.learning.vec_env import MixtureVecEnv, SB3VecEnv

ENV_ID = "CMGSlew-v1"
SHORT = {"scenario": "paper_yaw_offset", "horizon": 20.0}
CUBIC = ActionMap("cubic", 0.02)


@pytest.mark.parametrize(
    "action_map", [CUBIC, ActionMap("cubic", 0.3), ActionMap("linear", 0.1)], ids=str
)
def test_the_inverse_maps_back_onto_the_action_to_float32_rounding(action_map):
    x = np.linspace(-1, 1, 40001)
    y = action_map.apply(x).astype(np.float64)
    back = action_map.inverse(y)
    np.testing.assert_allclose(action_map.apply(back), y, rtol=0, atol=2.5e-7)
    np.testing.assert_allclose(back, x, rtol=0, atol=1e-6 / min(1.0, action_map.scale))
    # tiny actions keep their resolution (no cancellation near 0): f(inverse(y)) = y in
    # float64 to rounding, relative to y
    tiny = np.array([1e-9, -3e-6, 2e-4])
    x = action_map.inverse(tiny)
    s = action_map.scale
    f = s * x + (1 - s) * x**3 if action_map.kind == "cubic" else s * x
    np.testing.assert_allclose(f, tiny, rtol=1e-12)


def test_the_inverse_of_a_linear_map_saturates_beyond_its_range():
    m = ActionMap("linear", 0.1)
    np.testing.assert_array_equal(m.inverse(np.array([0.5, -0.2, 0.05])), [1.0, -1.0, 0.5])
    np.testing.assert_array_equal(
        agent_labels(np.array([[0.05]]), ActionMap()), np.float32([[0.05]])
    )


def _policy(env, seed: int = 0) -> ActorCriticPolicy:
    torch.manual_seed(seed)
    return ActorCriticPolicy(
        env.observation_space, env.action_space, lambda _: 1e-3, net_arch=dict(pi=[64, 64], vf=[16])
    )


def test_a_student_with_a_map_is_fitted_in_its_units_and_acts_in_the_envs():
    env = acting_env(ENV_ID, SHORT)
    label = expert_labeller("pinv", env.config)
    train_set, _ = rollout(ENV_ID, SHORT, label, 16, 100)
    held_out, _ = rollout(ENV_ID, SHORT, label, 4, 900)
    norm = normalization_of(train_set.observations, env.observation_space)
    policy = _policy(env)
    before = float(action_error(policy, norm, held_out, CUBIC).mean())
    behaviour_cloning(
        policy, norm, train_set, epochs=100, batch_size=64, huber_delta=0.5, action_map=CUBIC
    )
    after = float(action_error(policy, norm, held_out, CUBIC).mean())
    # the expert's env actions are ~5e-3 (mean square ~3e-5): the mapped student's
    # actions meet them; read as env actions, its raw outputs (~0.25) do not
    assert after < 2e-6 < before, (after, before)
    assert float(action_error(policy, norm, held_out).mean()) > 100 * after
    obs = held_out.observations[:64]
    learner = LearnerPolicy(policy, norm, CUBIC)
    raw, _ = LearnerPolicy(policy, norm).predict(obs)
    np.testing.assert_array_equal(learner.predict(obs)[0], CUBIC.apply(raw))


def test_a_mixture_sub_env_is_the_single_env_of_its_task():
    tasks = [{}, {"disturbance": {"constant_torque": 2.0}}, {"max_yaw_offset_deg": 60.0}]
    kwargs = {"scenario": "paper_yaw_offset", "max_yaw_offset_deg": 20.0}
    mix = MixtureVecEnv.of_tasks(7, ENV_ID, kwargs, tasks)
    assert mix.num_envs == 7 and [s.stop - s.start for s in mix.slices] == [3, 2, 2]
    mix.seed(50)
    obs = mix.reset()
    rng = np.random.default_rng(0)
    actions = rng.uniform(-0.05, 0.05, (5, 7, 4)).astype(np.float32)
    steps = []
    for a in actions:
        mix.step_async(a)
        steps.append(mix.step_wait())
    task_of = [0, 0, 0, 1, 1, 2, 2]
    for i in (0, 2, 3, 6):
        single = gym.make(ENV_ID, **{**kwargs, **tasks[task_of[i]]})
        o, _ = single.reset(seed=50 + i)
        np.testing.assert_array_equal(o, obs[i])
        for k, a in enumerate(actions):
            o, r, *_ = single.step(a[i])
            np.testing.assert_array_equal(o, steps[k][0][i])
            assert np.float32(r) == steps[k][1][i]
    # the tasks differ: the disturbed sub-env's episode is not the nominal one's
    assert not np.array_equal(steps[-1][0][3], steps[-1][0][0])
    mix.close()


def test_a_mixture_of_unequal_spaces_and_bad_tasks_are_refused():
    with pytest.raises(ValueError, match="same spaces"):
        MixtureVecEnv([SB3VecEnv(1, env_id="CMGSlew-v0"), SB3VecEnv(1, env_id=ENV_ID)])
    hp = {"n_envs": 2, "n_timesteps": 10, "policy": "MlpPolicy", "env_kwargs": SHORT}
    with pytest.raises(ValueError, match="cannot cover 3 tasks"):
        TrainSpec.from_hyperparams("ppo", {**hp, "tasks": [{}, {}, {}]}, env_id=ENV_ID)
    with pytest.raises(ValueError, match="list of env-kwarg mappings"):
        TrainSpec.from_hyperparams("ppo", {**hp, "tasks": {"horizon": 10.0}}, env_id=ENV_ID)
    with pytest.raises(ValueError, match="not with a residual"):
        TrainSpec.from_hyperparams(
            "ppo", {**hp, "tasks": [{}]}, residual="reference", env_id=ENV_ID
        )
    spec = TrainSpec.from_hyperparams(
        "ppo", {**hp, "tasks": [{}, {"horizon": 30.0}]}, env_id=ENV_ID
    )
    with pytest.raises(ValueError, match="only with the native vec env"):
        make_env(spec, 2, 0, backend="dummy")
    venv = make_env(spec, 2, 0)
    assert venv.reset().shape == (2, 32)
    venv.close()


def test_init_from_checks_an_agent_against_a_mixture_run():
    """The probe env of ``--init-from`` is the run's mixture (one sub-env per task)."""
    from pathlib import Path

    import yaml

    from training.learning.train import _initial_agent

    root = Path(__file__).parent.parent
    config = yaml.safe_load((root / "training/configs/ppo_v1.yml").read_text())["CMGSlew-v1"]
    spec = TrainSpec.from_hyperparams(
        "ppo", {**config, "tasks": [{}, {"horizon": 150.0}]}, env_id=ENV_ID
    )
    agent = root / "training/pretrained/ppo_v1_s0"
    assert _initial_agent(agent, "ppo", spec, 0).record["path"] == str(agent)


def test_frozen_observation_statistics_stay_those_the_run_started_from(tmp_path):
    """``freeze_obs_normalization``: a mixture run from ``--init-from`` ends with the
    initial agent's observation statistics; without it they move."""
    import json

    import yaml

    from training.learning.train import train

    start = tmp_path / "start"
    hp = {"n_timesteps": 512, "n_envs": 2, "policy": "MlpPolicy", "n_steps": 128,
          "batch_size": 128, "n_epochs": 1, "normalize": "dict(norm_obs=True, norm_reward=True)",
          "policy_kwargs": "dict(net_arch=dict(pi=[16], vf=[16]))", "env_kwargs": SHORT}  # fmt: skip
    (tmp_path / "a.yml").write_text(yaml.safe_dump({ENV_ID: hp}))
    train("ppo", config=tmp_path / "a.yml", out=start, eval_episodes=1, progress=False)
    before = json.loads((start / "normalization.json").read_text())
    ends = {}
    for freeze in (True, False):
        cfg = {**hp, "freeze_obs_normalization": freeze, "tasks": [{}, {"horizon": 30.0}]}
        (tmp_path / "b.yml").write_text(yaml.safe_dump({ENV_ID: cfg}))
        out = tmp_path / f"run_{freeze}"
        train("ppo", config=tmp_path / "b.yml", out=out, init_from=start, eval_episodes=1,
              progress=False)  # fmt: skip
        ends[freeze] = json.loads((out / "normalization.json").read_text())
    assert ends[True]["mean"] == before["mean"] and ends[True]["var"] == before["var"]
    assert ends[False]["mean"] != before["mean"]
    with pytest.raises(ValueError, match="freeze_obs_normalization: needs normalize"):
        TrainSpec.from_hyperparams(
            "ppo", {**hp, "normalize": False, "freeze_obs_normalization": True}, env_id=ENV_ID
        )

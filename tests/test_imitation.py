"""Learning from the expert: demonstrations, behaviour cloning, DAgger, the first-observation
memory, and cmg-gym train's imitation phase."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.vec_env import VecMonitor

from baselines.evaluation import evaluate
from training.agents.loading import acting_env, load_policy
from training.agents.memory import HISTORY_LENGTH, Memory, MemoryPolicy
from training.learning.imitation import (
    Demonstrations,
    ImitationConfig,
    LearnerPolicy,
    action_error,
    behaviour_cloning,
    dagger,
    expert_labeller,
    normalization_of,
    rollout,
    rollout_tasks,
)
from training.learning.train import TrainSpec, train
from training.learning.vec_env import MemoryVecEnv, SB3VecEnv

ENV_ID = "CMGSlew-v1"
SHORT = {"scenario": "paper_yaw_offset", "horizon": 20.0}


@pytest.fixture(scope="module")
def short_env():
    return acting_env(ENV_ID, SHORT)


def _policy(env, width: int = 64, seed: int = 0, memory: bool = False) -> ActorCriticPolicy:
    torch.manual_seed(seed)
    space = (
        Memory("first_observation").space(env.observation_space)
        if memory
        else env.observation_space
    )
    return ActorCriticPolicy(
        space, env.action_space, lambda _: 1e-3, net_arch=dict(pi=[width, width], vf=[16])
    )


def test_rollout_records_every_step_with_the_experts_labels(short_env):
    label = expert_labeller("pinv", short_env.config)
    demos, stats = rollout(ENV_ID, SHORT, label, 3, 40)
    steps = short_env.config.max_steps
    assert len(demos) == 3 * steps
    assert sorted(set(demos.episodes.tolist())) == [40, 41, 42]
    assert demos.steps.max() == steps - 1 and np.all(demos.rounds == 0)
    assert stats.expert_share == 1.0
    # the labels are the expert's actions on those very observations
    first = demos.steps == 0
    again = label(demos.observations[first], {}, np.ones(first.sum(), dtype=bool))
    np.testing.assert_array_equal(again, demos.actions[first])


def test_demonstrations_save_and_load_round_trip(short_env, tmp_path):
    demos, _ = rollout(ENV_ID, SHORT, expert_labeller("pinv", short_env.config), 2, 0)
    demos.metadata["expert"] = "pinv"
    path = demos.save(tmp_path / "d.npz")
    back = Demonstrations.load(path)
    for name in ("observations", "actions", "episodes", "steps", "rounds"):
        np.testing.assert_array_equal(getattr(back, name), getattr(demos, name))
    assert back.metadata["expert"] == "pinv" and back.metadata["env_id"] == ENV_ID
    with np.load(path, allow_pickle=False) as data:
        meta = json.loads(str(data["metadata"]))
    assert meta["format"] == "cmg-gym-demonstrations" and meta["format_version"] == 1


def test_malformed_demonstrations_name_the_problem(tmp_path):
    with pytest.raises(FileNotFoundError, match="no such file"):
        Demonstrations.load(tmp_path / "missing.npz")
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="not a readable .npz"):
        Demonstrations.load(bad)
    partial = tmp_path / "partial.npz"
    np.savez(partial, observations=np.zeros((2, 3)))
    with pytest.raises(ValueError, match="has no actions"):
        Demonstrations.load(partial)
    other = tmp_path / "other.npz"
    arrays = {k: np.zeros(2) for k in ("episodes", "steps", "rounds")}
    np.savez(other, observations=np.zeros((2, 3)), actions=np.zeros((2, 1)),
             metadata=np.array(json.dumps({"format": "x"})), **arrays)  # fmt: skip
    with pytest.raises(ValueError, match="'format' must be"):
        Demonstrations.load(other)
    truncated = tmp_path / "truncated.npz"
    good = Demonstrations(np.zeros((2, 3), np.float32), np.zeros((2, 1), np.float32),
                          np.zeros(2, np.int64), np.zeros(2, np.int32), np.zeros(2, np.int16))  # fmt: skip
    good.save(truncated)
    truncated.write_bytes(truncated.read_bytes()[:40])
    with pytest.raises(ValueError, match="not a readable .npz"):
        Demonstrations.load(truncated)
    assert zipfile.is_zipfile(tmp_path / "truncated.npz") is False


def test_behaviour_cloning_lowers_the_action_error_on_held_out_expert_states(short_env):
    label = expert_labeller("pinv", short_env.config)
    train_set, _ = rollout(ENV_ID, SHORT, label, 16, 100)
    held_out, _ = rollout(ENV_ID, SHORT, label, 4, 900)
    norm = normalization_of(train_set.observations, short_env.observation_space)
    policy = _policy(short_env)
    before = float(action_error(policy, norm, held_out).mean())
    fit = behaviour_cloning(policy, norm, train_set, epochs=30, huber_delta=0.01)
    after = float(action_error(policy, norm, held_out).mean())
    # the expert's actions here are ~5e-3 in size (mean square ~3e-5)
    assert after < 2e-6, after
    assert after < 0.05 * before
    assert fit.train_mse < 2e-6 and fit.samples == len(train_set)


def test_dagger_grows_the_dataset_with_learner_states_labelled_by_the_expert(short_env):
    label = expert_labeller("pinv", short_env.config)
    policy = _policy(short_env)
    base, _ = rollout(ENV_ID, SHORT, label, 4, 0)
    norm = normalization_of(base.observations, short_env.observation_space)
    cfg = ImitationConfig(expert="pinv", episodes=4, rounds=2, beta=0.0, epochs=2, seed=0)
    demos, history = dagger(policy, norm, ENV_ID, [(SHORT, label)], cfg, dataset=base)
    steps = short_env.config.max_steps
    assert len(demos) == 3 * 4 * steps
    assert [h["samples"] for h in history] == [4 * steps, 8 * steps, 12 * steps]
    for k in (1, 2):
        rows = demos.rounds == k
        assert rows.sum() == 4 * steps
        assert history[k]["rollout"]["expert_share"] == 0.0
        # round k's episodes are new ones (seeds k * episodes on)
        assert set(demos.episodes[rows].tolist()) == set(range(4 * k, 4 * k + 4))
        # labelled by the expert, at states the learner (not the expert) visited
        starts = demos.steps[rows] == 0
        obs = demos.observations[rows]
        expert_path, _ = rollout(ENV_ID, SHORT, label, 4, 4 * k)
        assert not np.allclose(obs[~starts], expert_path.observations[expert_path.steps > 0])
        first = obs[starts]
        np.testing.assert_array_equal(
            label(first, {}, np.ones(len(first), dtype=bool)), demos.actions[rows][starts]
        )


def test_a_mixture_of_tasks_splits_the_episodes_and_gives_each_its_seeds(short_env):
    tasks = [
        (SHORT, expert_labeller("pinv", short_env.config)),
        ({**SHORT, "fault": {"probability": 1.0, "time_min": 5.0, "time_max": 5.0}},
         expert_labeller("privileged", acting_env(ENV_ID, {**SHORT, "fault": {
             "probability": 1.0, "time_min": 5.0, "time_max": 5.0}}).config)),
    ]  # fmt: skip
    demos, stats = rollout_tasks(ENV_ID, tasks, 5, 10)
    steps = short_env.config.max_steps
    assert stats.episodes == 5 and len(demos) == 5 * steps
    assert sorted(set(demos.episodes.tolist())) == [10, 11, 12, 13, 14]
    # 3 episodes of the first task, 2 of the second: those see a stuck gimbal
    sigma = demos.observations[:, 7:11]
    stuck = [e for e in range(10, 15)
             if np.any(np.all(np.diff(sigma[demos.episodes == e][12:], axis=0) == 0, axis=0))]  # fmt: skip
    assert stuck == [13, 14]
    assert demos.metadata["tasks"][1]["fault"]["probability"] == 1.0
    with pytest.raises(ValueError, match="cannot cover 2 tasks"):
        rollout_tasks(ENV_ID, tasks, 1, 0)


def test_the_privileged_teacher_reads_the_truth_and_the_student_sees_observations():
    kw = {"scenario": "paper_yaw_offset", "max_yaw_offset_deg": 20.0,
          "sensing": {"attitude_bias_deg": 2.0, "attitude_noise_deg": 0.5},
          "disturbance": {"constant_torque": 2.0},
          "fault": {"probability": 1.0, "time_min": 40.0, "time_max": 40.0}}  # fmt: skip
    env = acting_env(ENV_ID, kw)
    teacher = expert_labeller("privileged", env.config)
    demos, stats = rollout(ENV_ID, kw, teacher, 6, 3, memory="history")
    # the student's input holds the env's (biased, noisy) observations only: the latest
    # four, newest first; the truth is in info, which the dataset does not keep
    k = env.observation_space.shape[0]
    assert demos.observations.shape[1] == 4 * k
    ep = demos.episodes == 3
    obs = demos.observations[ep]
    np.testing.assert_array_equal(obs[1:, k : 2 * k], obs[:-1, :k])
    # the observations are the measured ones: the biased error quaternion is off the truth
    import gymnasium as gym

    venv = gym.make_vec(ENV_ID, num_envs=1, vectorization_mode="vector_entry_point", **kw)
    first, info = venv.reset(seed=3)
    np.testing.assert_array_equal(obs[0, :k], first[0])
    true_q = info["quaternion"][0]
    target = venv.unwrapped.target_quaternion[0]
    from cmg_gym import physics

    e_true = physics.quaternion_multiply(physics.quaternion_conjugate(true_q), target)
    assert not np.allclose(first[0, :4], np.sign(e_true[0]) * e_true, atol=1e-3)
    # the teacher's label at the first state is a function of the truth: the same truth
    # under other sensor errors gives the same label
    label = teacher(first, {**info, "target_quaternion": venv.unwrapped.target_quaternion},
                    np.ones(1, bool))  # fmt: skip
    np.testing.assert_array_equal(label, teacher(first * 0.0, {**info, "target_quaternion":
                                  venv.unwrapped.target_quaternion}, np.ones(1, bool)))  # fmt: skip
    # and it knows the disturbance and the fault: with no feature the labels differ
    nominal = expert_labeller(
        "privileged", acting_env(ENV_ID, {"scenario": "paper_yaw_offset"}).config
    )
    info_nominal = {key: v for key, v in info.items() if key != "task"}
    assert not np.allclose(
        label, nominal(first, {**info_nominal, "target_quaternion": target[None]}, np.ones(1, bool))
    )
    assert stats.expert_share == 1.0


def test_first_observation_memory_remembers_each_episodes_start(short_env):
    seen = []

    class Recorder:
        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            seen.append(np.array(obs))
            return np.zeros((len(obs), 4), np.float32), None

    policy = MemoryPolicy(Recorder(), "first_observation")
    a = np.arange(6, dtype=np.float32).reshape(2, 3)
    _, state = policy.predict(a, episode_start=np.array([True, True]))
    _, state = policy.predict(a + 10, state=state, episode_start=np.array([False, True]))
    np.testing.assert_array_equal(seen[1][:, 3:], np.array([a[0], a[1] + 10]))
    np.testing.assert_array_equal(seen[1][:, :3], a + 10)
    # no state handed in: the current observation is the first
    policy.predict(a + 20)
    np.testing.assert_array_equal(seen[2][:, 3:], a + 20)
    # one observation at a time
    _, s1 = policy.predict(a[0], episode_start=True)
    policy.predict(a[0] + 5, state=s1, episode_start=False)
    np.testing.assert_array_equal(seen[-1][0, 3:], a[0])


def test_history_memory_holds_the_last_observations_newest_first():
    seen = []

    class Recorder:
        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            seen.append(np.array(obs))
            return np.zeros((len(obs), 4), np.float32), None

    policy = MemoryPolicy(Recorder(), "history")
    k = 3
    state = None
    for t in range(HISTORY_LENGTH + 2):
        obs = np.full((2, k), float(t), dtype=np.float32)
        _, state = policy.predict(obs, state=state, episode_start=np.array([t == 0, t in (0, 4)]))
    # env 0: the last HISTORY_LENGTH steps, newest first; env 1 restarted at t = 4
    last = HISTORY_LENGTH + 1
    expected0 = np.concatenate([np.full(k, float(last - j)) for j in range(HISTORY_LENGTH)])
    expected1 = np.concatenate([np.full(k, v) for v in (5.0, 4.0, 4.0, 4.0)])
    np.testing.assert_array_equal(seen[-1][0], expected0)
    np.testing.assert_array_equal(seen[-1][1], expected1)
    assert Memory("history").space(spaces_box(k)).shape == (HISTORY_LENGTH * k,)


def spaces_box(k: int):
    from gymnasium import spaces

    return spaces.Box(-1.0, 1.0, (k,), np.float32)


def test_first_observation_vec_env_matches_the_policy_wrapper():
    venv = MemoryVecEnv(VecMonitor(SB3VecEnv(2, env_id=ENV_ID, **SHORT)), "first_observation")
    venv.seed(3)
    obs = venv.reset()
    k = obs.shape[1] // 2
    np.testing.assert_array_equal(obs[:, :k], obs[:, k:])
    first = obs[:, k:].copy()
    steps = acting_env(ENV_ID, SHORT).config.max_steps
    for step in range(steps):
        obs, _, dones, infos = venv.step(np.zeros((2, 4), np.float32))
        if step < steps - 1:
            assert not dones.any()
            np.testing.assert_array_equal(obs[:, k:], first)
    assert dones.all()
    # the ended episode's last observation carries its own first observation
    np.testing.assert_array_equal(infos[0]["terminal_observation"][k:], first[0])
    np.testing.assert_array_equal(obs[:, :k], obs[:, k:])  # the next episode starts


def _imitation_config(tmp_path: Path, **imitation) -> Path:
    hp = {
        "n_timesteps": 512,
        "policy": "MlpPolicy",
        "n_envs": 4,
        "normalize": "dict(norm_obs=True, norm_reward=True)",
        "n_steps": 64,
        "batch_size": 128,
        "n_epochs": 2,
        "policy_kwargs": "dict(net_arch=dict(pi=[32, 32], vf=[32]), log_std_init=-2.0)",
        "memory": "first_observation",
        # 20 s episodes end short of the target: keep the expert's "failed" episodes
        "imitation": {
            "expert": "pinv",
            "drop_failed": False,
            "episodes": 2,
            "rounds": 1,
            "epochs": 2,
            "critic_warmup": 1,
            "bc_learning_rate": 1e-4,
            **imitation,
        },  # fmt: skip
        "env_kwargs": SHORT,
    }
    path = tmp_path / "bc.yml"
    path.write_text(yaml.safe_dump({ENV_ID: hp}))
    return path


@pytest.fixture(scope="module")
def bc_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("bc")
    out = tmp / "run"
    summary = train("ppo", config=_imitation_config(tmp), out=out, eval_episodes=2,
                    progress=False, command="test")  # fmt: skip
    return out, summary


def test_train_with_imitation_writes_the_dataset_and_the_cloned_agent(bc_run):
    out, summary = bc_run
    run = json.loads((out / "run.json").read_text())
    steps = acting_env(ENV_ID, SHORT).config.max_steps
    demos = Demonstrations.load(out / "demonstrations.npz")
    assert len(demos) == 2 * 2 * steps == run["imitation"]["samples"]
    assert demos.metadata["expert"] == "pinv"
    assert demos.observations.shape[1] == 2 * 32  # the first-observation memory
    assert [r.get("round") for r in run["imitation"]["rounds"][1:]] == [0, 1]
    assert run["wall_time_s"] >= run["imitation"]["wall_time_s"] > 0
    agent = json.loads((out / "agent.json").read_text())
    assert agent["memory"] == "first_observation"
    assert agent["observation_space"]["shape"] == [64]
    assert (out / "imitation" / "agent.json").is_file()
    assert summary["timesteps"] >= 512


def test_a_memory_agent_round_trips_through_the_safe_format(bc_run):
    out, _ = bc_run
    policy = load_policy(out)
    assert isinstance(policy, MemoryPolicy)
    first = evaluate(policy, "paper_yaw_offset", 3, 7, env_kwargs={"horizon": 20.0},
                     env_id=ENV_ID, progress=False)  # fmt: skip
    again = evaluate(load_policy(out), "paper_yaw_offset", 3, 7, env_kwargs={"horizon": 20.0},
                     env_id=ENV_ID, progress=False)  # fmt: skip
    assert first.episodes == again.episodes
    # the same network fed the wrong memory acts otherwise: the memory is used
    obs = acting_env(ENV_ID, SHORT).observation_space.sample()
    state = np.full((2, obs.size), 0.5, dtype=np.float32)
    a1, s1 = policy.predict(obs, state=state, episode_start=False)
    a2, _ = policy.predict(obs, state=None)
    np.testing.assert_array_equal(s1[1], state[1])
    np.testing.assert_array_equal(s1[0], obs)
    assert not np.allclose(a1, a2)


def test_imitation_config_errors_name_the_problem(tmp_path):
    hp = yaml.safe_load(_imitation_config(tmp_path).read_text())[ENV_ID]
    for change, match in (
        ({"imitation": {"bogus": 1}}, "unknown keys"),
        ({"imitation": {"beta": 2.0}}, r"imitation.beta: must lie in \[0, 1\]"),
        ({"imitation": {"episodes": 0}}, "imitation.episodes: must be an integer >= 1"),
        ({"imitation": {"noise_std": -1}}, "imitation.noise_std: must be >= 0"),
        ({"memory": "lstm"}, "memory: expected null or one of"),
    ):
        with pytest.raises(ValueError, match=match):
            TrainSpec.from_hyperparams("ppo", {**hp, **change}, env_id=ENV_ID)
    with pytest.raises(ValueError, match="implemented for ppo, not sac"):
        TrainSpec.from_hyperparams("sac", {"imitation": {}}, env_id=ENV_ID)
    spec = TrainSpec.from_hyperparams("ppo", {**hp, "n_timesteps": 0}, env_id=ENV_ID)
    assert spec.n_timesteps == 0 and spec.imitation.memory == "first_observation"
    with pytest.raises(ValueError, match="n_timesteps >= 1"):
        TrainSpec.from_hyperparams("ppo", {"n_timesteps": 0}, env_id=ENV_ID)


def test_learner_policy_is_the_networks_clipped_action(short_env):
    policy = _policy(short_env)
    obs = np.stack([short_env.observation_space.sample() for _ in range(5)])
    norm = normalization_of(obs)
    action, _ = LearnerPolicy(policy, norm).predict(obs)
    direct, _ = policy.predict(norm.apply(obs).astype(np.float32), deterministic=True)
    np.testing.assert_array_equal(action, np.clip(direct, -1, 1))


@pytest.mark.slow
def test_a_cloned_agent_slews_before_any_rl():
    """BC then DAgger on the pinv regulator (paper's slew from yaw offsets up to 10 deg):
    the learner alone succeeds where an untrained network never does."""
    kw = {"scenario": "paper_yaw_offset", "max_yaw_offset_deg": 10.0}
    env = acting_env(ENV_ID, kw)
    label = expert_labeller("pinv", env.config)
    policy = _policy(env)
    base, _ = rollout(ENV_ID, kw, label, 8, 100)
    norm = normalization_of(base.observations, env.observation_space)

    def success() -> float:
        result = evaluate(LearnerPolicy(policy, norm), "paper_yaw_offset", 8, 5000,
                          env_kwargs={"max_yaw_offset_deg": 10.0}, env_id=ENV_ID, progress=False)  # fmt: skip
        return result.aggregate["success_rate"]

    untrained = success()
    cfg = ImitationConfig(expert="pinv", episodes=8, rounds=4, beta=0.5, epochs=20, seed=100)
    dagger(policy, norm, ENV_ID, [(kw, label)], cfg, dataset=base)
    assert untrained == 0.0
    assert success() >= 0.75


def test_a_memory_agent_exports_to_onnx_with_its_memory_input(bc_run, tmp_path):
    onnx = pytest.importorskip("onnx")
    from training.agents.export import export_onnx
    from training.agents.inference import agent_policy
    from training.agents.loading import load_agent_files

    out, _ = bc_run
    meta, state, norm = load_agent_files(out)
    report = export_onnx(agent_policy(meta, state, norm, "test"), tmp_path / "a.onnx")
    # the graph reads the memory's input (current and first observation) and matches
    # the compiled path on it (export_onnx checks 10^4 inputs)
    assert report["observation_shape"] == [64]
    props = {p.key: p.value for p in onnx.load(tmp_path / "a.onnx").metadata_props}
    assert props["memory"] == "first_observation"

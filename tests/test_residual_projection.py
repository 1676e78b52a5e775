"""A residual correction kept to torque-free gimbal motion (``projection: null``,
training.agents.residual.project): it makes no torque, it goes through the safe format,
the loader and ONNX's metadata as written, a zero correction is its base bit for bit, and
a bad projection is refused with a one-line error.
"""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import onnxruntime as ort
import pytest

from cmg_gym import physics
from cmg_gym.config import decode_observation
from training.agents.export import export_onnx
from training.agents.format import AGENT_FILE, agent_json, read_agent_files, write_agent_files
from training.agents.inference import agent_policy
from training.agents.loading import acting_env, load_policy
from training.agents.residual import ResidualPolicy, combine, make_base_policy, project
from training.learning.residual import ResidualWrapper
from training.learning.train import TrainSpec

DATA = Path(__file__).parent / "data" / "agents"


def _states(
    n_seeds: int = 6, steps: int = 12, env_id: str = "CMGSlew-v1"
) -> tuple[np.ndarray, gym.Env]:
    """Observations at gimbal angles away from home (random rates)."""
    env = gym.make(env_id, scenario="random")
    rng = np.random.default_rng(3)
    out = []
    for seed in range(n_seeds):
        obs, _ = env.reset(seed=seed)
        for _ in range(steps):
            obs = env.step(rng.uniform(-0.3, 0.3, 4).astype(np.float32))[0]
            out.append(obs)
    return np.stack(out), env


def test_a_null_projected_correction_makes_no_torque():
    obs, env = _states()
    cluster = env.unwrapped.config.cluster
    a = np.random.default_rng(4).uniform(-1, 1, (len(obs), 4))
    p = project(a, obs, "null", cluster)
    jac = physics.cmg_jacobian(decode_observation(obs)["gimbal_angles"], cluster)
    torque = np.einsum("nij,nj->ni", jac, p)
    full = np.einsum("nij,nj->ni", jac, np.clip(a, -1, 1))
    assert np.max(np.abs(torque)) < 1e-9 * np.max(np.abs(full))
    assert np.min(np.linalg.norm(p, axis=1)) > 1e-3  # it is not zero: the gimbals move
    np.testing.assert_allclose(project(p, obs, "null", cluster), p, atol=1e-12)  # a projection
    assert np.array_equal(project(a * 3, obs, "none", cluster), np.clip(a * 3, -1, 1))
    # at the box's corners the null component can leave the box: it is shrunk as a whole,
    # so it stays in the box and in the null space
    corners = np.sign(a)
    n = physics.null_vector(
        physics.unit_jacobian(decode_observation(obs)["gimbal_angles"], cluster.pyramid_angle)
    )
    unshrunk = np.sum(n * corners, axis=1, keepdims=True) / np.sum(n * n, axis=1, keepdims=True) * n
    assert np.max(np.abs(unshrunk)) > 1.0  # the case exists in these states
    pc = project(corners, obs, "null", cluster)
    assert np.max(np.abs(pc)) <= 1.0 + 1e-12
    assert np.max(np.abs(np.einsum("nij,nj->ni", jac, pc))) < 1e-9 * np.max(np.abs(full))


def test_a_null_correction_leaves_the_body_rate_where_a_free_one_moves_it():
    """One 0.5 s step of the real dynamics: the same-size correction, projected or not."""
    obs, env = _states(n_seeds=1, steps=20)
    cluster = env.unwrapped.config.cluster
    a_rl = np.array([0.7, -0.4, 0.9, 0.2])
    p = project(a_rl, obs[-1], "null", cluster)
    free = p[[1, 2, 3, 0]]  # the same norm, not along the null vector
    base = np.zeros(4, dtype=np.float32)

    def body_rate_after(correction: np.ndarray) -> np.ndarray:
        e = gym.make("CMGSlew-v1", scenario="random")
        e.reset(seed=0)
        rng = np.random.default_rng(3)
        for _ in range(20):  # the path of _states(n_seeds=1, steps=20)
            e.step(rng.uniform(-0.3, 0.3, 4).astype(np.float32))
        return e.step(combine(base, correction, 0.01))[4]["omega"]

    still = body_rate_after(np.zeros(4))
    moved_null = np.abs(body_rate_after(p) - still).max()
    moved_free = np.abs(body_rate_after(free) - still).max()
    assert moved_free > 1e-6
    assert moved_null < 0.02 * moved_free


def _null_agent(tmp_path: Path, zero: bool = False) -> Path:
    meta, state, norm = read_agent_files(DATA / "sac_residual")
    if zero:  # SAC's mean layer at zero: tanh(0) = 0, rescaled to the box's centre, 0
        state = {
            k: (np.zeros_like(v) if k.startswith("actor.mu.") else v) for k, v in state.items()
        }
    doc = agent_json(
        meta.algo, env_id=meta.env_id, env_kwargs={**meta.env_kwargs, "horizon": 60.0},
        policy_kwargs=meta.policy_kwargs, observation_space=meta.observation_space,
        action_space=meta.action_space, num_timesteps=meta.num_timesteps,
        residual=meta.residual, residual_scale=meta.residual_scale, residual_projection="null",
    )  # fmt: skip
    return write_agent_files(tmp_path / ("zero" if zero else "null"), doc, state, norm)


def test_a_null_residual_agent_round_trips_and_acts_as_its_file_says(tmp_path):
    out = _null_agent(tmp_path)
    doc = json.loads((out / AGENT_FILE).read_text())
    assert doc["format_version"] == 3 and doc["residual_projection"] == "null"
    meta, state, norm = read_agent_files(out)
    assert meta.residual_projection == "null"
    env = acting_env(meta.env_id, meta.env_kwargs)
    policy = load_policy(out, env.config)
    assert isinstance(policy, ResidualPolicy) and policy.projection == "null"
    obs, _ = _states(n_seeds=2, steps=5, env_id=meta.env_id)
    got, _ = policy.predict(obs)
    a_rl, _ = policy.agent.predict(obs)
    a_base, _ = make_base_policy(meta.residual, env.config).predict(
        obs, episode_start=np.ones(len(obs), dtype=bool)
    )
    expected = combine(a_base, project(a_rl, obs, "null", env.config.cluster), meta.residual_scale)
    assert np.array_equal(got, expected)
    # the projection did something: beyond the float32 rounding of the two sums
    assert np.max(np.abs(got - combine(a_base, a_rl, meta.residual_scale))) > 1e-3
    report = export_onnx(agent_policy(meta, state, norm, "test"), tmp_path / "agent.onnx")
    session = ort.InferenceSession(report["onnx"], providers=["CPUExecutionProvider"])
    assert session.get_modelmeta().custom_metadata_map["residual_projection"] == "null"


def test_a_null_residual_agent_with_zero_correction_is_its_base_bit_for_bit(tmp_path):
    out = _null_agent(tmp_path, zero=True)
    meta = read_agent_files(out)[0]
    env = acting_env(meta.env_id, meta.env_kwargs)
    agent = load_policy(out, env.config)
    base = make_base_policy(meta.residual, env.config)
    actions = []
    for policy in (agent, base):
        e = gym.make(meta.env_id, **meta.env_kwargs)
        obs, _ = e.reset(seed=3)
        done, start, acts = False, True, []
        while not done:
            a, _ = policy.predict(obs[None], episode_start=np.array([start]), deterministic=True)
            obs, _, terminated, truncated, _ = e.step(a[0])
            acts.append(np.asarray(a[0], dtype=np.float32))
            done, start = terminated or truncated, False
        actions.append(np.stack(acts))
    assert np.array_equal(actions[0], actions[1])


def test_a_bad_projection_is_refused_with_one_line(tmp_path):
    out = _null_agent(tmp_path)
    doc = json.loads((out / AGENT_FILE).read_text())
    (out / AGENT_FILE).write_text(json.dumps({**doc, "residual_projection": "sideways"}))
    with pytest.raises(ValueError, match="residual_projection") as err:
        read_agent_files(out)
    assert "\n" not in str(err.value)
    (out / AGENT_FILE).write_text(json.dumps({**doc, "residual": None}))
    with pytest.raises(ValueError, match="without a residual base"):
        read_agent_files(out)
    hp = {"n_timesteps": 1000, "env_wrapper": [{"training.residual.ResidualWrapper": {}}]}
    wrapper = hp["env_wrapper"][0]["training.residual.ResidualWrapper"]
    wrapper["projection"] = "sideways"
    with pytest.raises(ValueError, match="projection"):
        TrainSpec.from_hyperparams("ppo", hp, env_id="CMGSlew-v1")
    wrapper.pop("projection")
    wrapper["scael"] = 0.01
    with pytest.raises(ValueError, match="scael"):
        TrainSpec.from_hyperparams("ppo", hp, env_id="CMGSlew-v1")
    with pytest.raises(ValueError, match="projection"):
        ResidualWrapper(gym.make("CMGSlew-v1"), "reference", 0.01, projection="sideways")

"""The compiled forward pass (training.agents.inference) and its ONNX graph (training.agents.export)
against SB3's own ``predict``: for every shipped agent and for every policy variant the
safe format admits, over 10^4 observations each.

"Equal to float32 rounding" is checked against an independent reference: SB3's own
policy run in float64 (``policy.double()``), with the rounding scale of each action
derived from SB3's modules (machine epsilon times the magnitude the sums accumulate,
``|W| |x|`` carried through the layers). SB3's float32 actions are within that scale of
the float64 ones, and so must this path's and ONNX Runtime's be.
"""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch
from gymnasium import spaces

from training.agents.export import INPUT_NAME, OPSET, export_onnx, onnx_model
from training.agents.format import (
    POLICY_CLASSES,
    ObsNormalization,
    export_agent,
    read_agent,
    read_agent_files,
)
from training.agents.inference import agent_policy
from training.agents.loading import shipped_agents

N_OBS = 10_000
EPS32 = float(np.finfo(np.float32).eps)
SLOPE = {"GELU": 1.13, "SiLU": 1.1}


def _actor_modules(policy) -> list[torch.nn.Module]:
    """SB3's actor as the sequence of modules its deterministic action runs through."""
    if hasattr(policy, "mlp_extractor"):  # PPO
        return [*policy.mlp_extractor.policy_net, policy.action_net]
    mu = policy.actor.mu
    if hasattr(policy.actor, "latent_pi"):  # SAC
        return [*policy.actor.latent_pi, *(mu if isinstance(mu, torch.nn.Sequential) else [mu])]
    return list(mu)  # TD3: its last module is the Tanh


def reference(policy, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(float64 actions, float32 rounding scale per action) of an SB3 policy at normalized
    observations ``x``: SB3's deterministic action computed in float64 by its own modules
    (``.double()``), and epsilon times
    the magnitude its sums accumulate (times the rescaling to the box)."""
    modules = [copy.deepcopy(m).double() for m in _actor_modules(policy)]
    with torch.no_grad():
        h = torch.as_tensor(x.reshape(len(x), -1), dtype=torch.float64)
        for module in modules:
            h = module(h)
        # The squashing of SAC's and gSDE's distributions (TD3's Tanh is its last module)
        if policy.squash_output and not isinstance(modules[-1], torch.nn.Tanh):
            h = torch.tanh(h)
    a = h.numpy()
    low = policy.action_space.low.astype(np.float64)
    high = policy.action_space.high.astype(np.float64)
    m = np.abs(x.reshape(len(x), -1).astype(np.float64))
    for module in _actor_modules(policy):
        if isinstance(module, torch.nn.Linear):
            w = module.weight.detach().double().numpy()
            m = m @ np.abs(w).T + np.abs(module.bias.detach().double().numpy())
        else:
            m = m * SLOPE.get(type(module).__name__, 1.0)
    if policy.squash_output:
        a = low + 0.5 * (a + 1.0) * (high - low)
        # plus the rounding of the rescaling itself, of the size of the box's numbers
        m = m * 0.5 * (high - low) + np.abs(low) + np.abs(high) + (high - low)
    return np.clip(a, low, high), EPS32 * m


def observations(space: spaces.Box, n: int = N_OBS, seed: int = 0) -> np.ndarray:
    return (
        np.random.default_rng(seed)
        .uniform(space.low, space.high, (n, *space.shape))
        .astype(np.float32)
    )


def assert_rounding_close(
    got: np.ndarray, sb3: np.ndarray, exact: np.ndarray, scale: np.ndarray
) -> None:
    got, sb3 = got.reshape(exact.shape), sb3.reshape(exact.shape)
    # The scale is that of float32 rounding: SB3's own float32 actions are within it ...
    assert np.all(np.abs(sb3 - exact) <= scale)
    # ... and so are this path's, and the two are within it of each other.
    assert np.all(np.abs(got - exact) <= scale), np.max(np.abs(got - exact) / scale)
    assert np.all(np.abs(got - sb3) <= scale)
    assert np.max(np.abs(got - sb3)) < 1e-4  # an absolute sanity bound on the scale itself


# -- every shipped agent ---------------------------------------------------------------------


AGENTS = shipped_agents() + shipped_agents(Path(__file__).parent / "data" / "agents")
"""The shipped agents and the retired ones kept as test data (SAC, TD3, residual SAC)."""


@pytest.fixture(scope="module", params=AGENTS, ids=[p.name for p in AGENTS])
def shipped(request):
    meta, policy, norm = read_agent(request.param)
    compiled = agent_policy(*read_agent_files(request.param), str(request.param))
    obs = observations(meta.observation_space)
    x = norm.apply(obs).astype(np.float32)
    sb3, _ = policy.predict(x, deterministic=True)
    exact, scale = reference(policy, x)
    return request.param, compiled, obs, sb3, exact, scale


def test_shipped_agents_act_as_sb3_to_float32_rounding(shipped):
    _, compiled, obs, sb3, exact, scale = shipped
    got, state = compiled.predict(obs)
    assert got.dtype == np.float32 and state is None
    assert_rounding_close(got, sb3, exact, scale)


def test_shipped_agents_onnx_graph_equals_the_compiled_path(shipped, tmp_path):
    path, compiled, obs, sb3, exact, scale = shipped
    report = export_onnx(compiled, tmp_path / "agent.onnx")
    model = onnx.load(report["onnx"])
    assert model.opset_import[0].version == OPSET >= 14
    residual = compiled.metadata.residual is not None
    assert [i.name for i in model.graph.input] == [INPUT_NAME]
    assert [o.name for o in model.graph.output] == ["residual_action" if residual else "action"]
    props = {p.key: p.value for p in model.metadata_props}
    assert props["env_id"] == compiled.metadata.env_id and props["algo"] == compiled.metadata.algo
    assert json.loads(props["env_kwargs"]) == compiled.metadata.env_kwargs
    got = ort.InferenceSession(report["onnx"]).run(None, {INPUT_NAME: obs})[0]
    assert got.shape == (len(obs), *compiled.metadata.action_space.shape)
    assert_rounding_close(got, sb3, exact, scale)
    ours, _ = compiled.predict(obs)
    assert np.all(np.abs(got - ours).reshape(exact.shape) <= scale)


def test_an_observation_gets_the_same_action_alone_or_in_any_batch():
    compiled = agent_policy(*read_agent_files(AGENTS[0]), str(AGENTS[0]))
    obs = observations(compiled.metadata.observation_space, 64, seed=3)
    batch, _ = compiled.predict(obs)
    for n in (1, 3, 17):
        np.testing.assert_array_equal(compiled.predict(obs[:n])[0], batch[:n])
    for o, a in zip(obs[:8], batch[:8], strict=True):
        np.testing.assert_array_equal(compiled.predict(o)[0], a)


# -- every variant the format admits -------------------------------------------------------------

OBS_SPACE = spaces.Box(-3.0, 3.0, (7,), np.float32)
BOX = spaces.Box(
    np.array([-2.0, 0.0, -1.0], np.float32), np.array([1.0, 5.0, 1.0], np.float32), dtype=np.float32
)
SYMMETRIC = spaces.Box(-1.0, 1.0, (3,), np.float32)

VARIANTS = {
    "ppo default": ("ppo", {}, SYMMETRIC),
    "ppo asymmetric box, list net_arch": ("ppo", {"net_arch": [32, 16]}, BOX),
    "ppo pi/vf, separate extractors": (
        "ppo", {"net_arch": {"pi": [24], "vf": [8, 8]}, "share_features_extractor": False}, BOX,
    ),
    "ppo gSDE": ("ppo", {"use_sde": True, "net_arch": [16, 16]}, BOX),
    "ppo gSDE squashed": ("ppo", {"use_sde": True, "squash_output": True}, BOX),
    "sac": ("sac", {"net_arch": [32, 32]}, BOX),
    "sac pi/qf, no hidden layer": ("sac", {"net_arch": {"pi": [], "qf": [16]}}, BOX),
    "sac gSDE, clipped mean": ("sac", {"use_sde": True, "net_arch": [16]}, BOX),
    "sac gSDE, no mean clip": ("sac", {"use_sde": True, "clip_mean": 0.0, "net_arch": [16]}, BOX),
    "td3 three layers": ("td3", {"net_arch": [24, 24, 24]}, BOX),
    **{
        f"ppo {act}": ("ppo", {"net_arch": [16, 16], "activation_fn": act}, SYMMETRIC)
        for act in ("ReLU", "ELU", "LeakyReLU", "GELU", "SiLU", "Sigmoid", "Identity")
    },
}  # fmt: skip


def _random_policy(algo: str, kwargs: dict, action_space: spaces.Box, seed: int):
    """An SB3 policy with random weights (larger than at initialization, so that the
    activations' nonlinear parts and the action box's edges are reached)."""
    from training.agents.format import ACTIVATIONS

    kwargs = dict(kwargs)
    if "activation_fn" in kwargs:
        kwargs["activation_fn"] = ACTIVATIONS[kwargs["activation_fn"]]
    torch.manual_seed(seed)
    policy = POLICY_CLASSES[algo](OBS_SPACE, action_space, lambda _: 1e-3, **kwargs)
    with torch.no_grad():
        for p in policy.parameters():
            p.mul_(2.0)
    return policy.eval()


@pytest.mark.parametrize("case", list(VARIANTS))
def test_every_admitted_variant_acts_as_sb3(case, tmp_path):
    algo, kwargs, action_space = VARIANTS[case]
    policy = _random_policy(algo, kwargs, action_space, seed=len(case))
    rng = np.random.default_rng(7)
    norm = ObsNormalization(
        mean=rng.normal(0, 1, 7), var=rng.uniform(0.1, 4, 7), clip_obs=5.0, epsilon=1e-8, count=9.0
    )
    export_agent(policy, algo, tmp_path, env_id="CMGSlew-v0", env_kwargs={}, normalization=norm,
                 num_timesteps=1)  # fmt: skip
    compiled = agent_policy(*read_agent_files(tmp_path), str(tmp_path))
    obs = observations(OBS_SPACE)
    x = norm.apply(obs).astype(np.float32)
    sb3, _ = policy.predict(x, deterministic=True)
    exact, scale = reference(policy, x)
    got, _ = compiled.predict(obs)
    assert_rounding_close(got, sb3, exact, scale)
    assert np.all((got >= action_space.low) & (got <= action_space.high))
    graph = onnx_model(compiled)
    onnx_actions = ort.InferenceSession(graph.SerializeToString()).run(None, {INPUT_NAME: obs})[0]
    assert_rounding_close(onnx_actions, sb3, exact, scale)


# -- what the compiled path refuses ----------------------------------------------------------


@pytest.fixture
def td3_files():
    return read_agent_files(next(p for p in AGENTS if p.name == "td3"))


def test_unknown_policy_arguments_and_weights_that_do_not_fit_are_refused(td3_files):
    import dataclasses

    meta, state, norm = td3_files
    odd = dataclasses.replace(meta, policy_kwargs={**meta.policy_kwargs, "layer_norm": True})
    with pytest.raises(ValueError, match=r"W: policy_kwargs \['layer_norm'\] are not understood"):
        agent_policy(odd, state, norm, "W")
    wide = dataclasses.replace(meta, policy_kwargs={**meta.policy_kwargs, "net_arch": [128, 64]})
    with pytest.raises(
        ValueError, match=r"W does not fit .*actor.mu.2.weight has shape \(128, 128\)"
    ):
        agent_policy(wide, state, norm, "W")
    missing = {k: v for k, v in state.items() if k != "actor.mu.4.bias"}
    with pytest.raises(ValueError, match="W does not fit the architecture: no 'actor.mu.4.bias'"):
        agent_policy(meta, missing, norm, "W")
    broken = {**state, "actor.mu.0.weight": np.full_like(state["actor.mu.0.weight"], np.nan)}
    with pytest.raises(ValueError, match="actor.mu.0.weight must hold finite floats"):
        agent_policy(meta, broken, norm, "W")


def test_bad_observations_and_stochastic_actions_are_refused(td3_files):
    compiled = agent_policy(*td3_files, "W")
    obs = np.zeros((2, 18), np.float32)
    obs[1, 4] = np.nan
    with pytest.raises(ValueError, match="observation: contains NaN or inf"):
        compiled.predict(obs)
    with pytest.raises(ValueError, match=r"expected shape \(18,\) or \(N, \*\(18,\)\)"):
        compiled.predict(np.zeros(17, np.float32))
    with pytest.raises(ValueError, match="deterministic=False"):
        compiled.predict(obs[0], deterministic=False)

"""The action map of a trained agent (training.agents.action_map) and the cluster set from a
YAML training config (issue 25).

The map goes through every path an agent's action takes: the safe format, the compiled
actor, the ONNX graph, the benchmark's loader, the training envs and the SB3 import; a
file with a bad map is refused; a residual agent whose correction is zero steps exactly
as its base; ``env_kwargs: {cluster: {...}}`` builds the CMGCluster Python would.
"""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import gymnasium as gym
import numpy as np
import onnxruntime as ort
import pytest
import yaml

from baselines.families import FAMILIES
from cmg_gym.params import CMGCluster
from training.agents.action_map import (
    IDENTITY,
    ActionMap,
    ActionMapWrapper,
    parse_action_map,
)
from training.agents.export import INPUT_NAME, export_onnx
from training.agents.format import (
    AGENT_FILE,
    FORMAT_VERSION,
    ObsNormalization,
    agent_json,
    export_agent,
    read_agent,
    read_agent_files,
    write_agent_files,
)
from training.agents.inference import agent_policy, rounding_bound
from training.agents.loading import acting_env, load_policy
from training.agents.residual import make_base_policy
from training.agents.sb3_files import zoo_record
from training.evaluation.benchmark import _acting_config, resolve_policy
from training.learning.train import TrainSpec, make_env, make_eval_env, read_env_config
from training.learning.vec_env import ActionMapVecEnv, SB3VecEnv

DATA = Path(__file__).parent / "data" / "agents"
PRETRAINED = Path(__file__).parent.parent / "training" / "pretrained"
SOURCES = [PRETRAINED / "ppo_v1_s0", DATA / "sac", DATA / "td3"]
"""One agent per algorithm: PPO clips its output to the box, SAC and TD3 squash it."""
MAPS = [ActionMap("linear", 0.05), ActionMap("cubic", 0.02), ActionMap("cubic", 0.3)]
N_OBS = 2000


def _observations(space, n: int = N_OBS) -> np.ndarray:
    return (
        np.random.default_rng(1)
        .uniform(space.low, space.high, (n, *space.shape))
        .astype(np.float32)
    )


# -- the map itself ----------------------------------------------------------------------------


@pytest.mark.parametrize("amap", MAPS, ids=str)
def test_maps_are_odd_monotone_and_reach_their_range(amap):
    a = np.linspace(-1, 1, 20001, dtype=np.float32)
    y = amap.apply(a)
    assert y.dtype == np.float32
    assert np.array_equal(amap.apply(-a), -y)  # odd, to the bit
    assert np.all(np.diff(y) >= 0)
    top = amap.scale if amap.kind == "linear" else 1.0  # cubic: the full rate limit at the edge
    assert math.isclose(float(y[-1]), top, rel_tol=1e-6)
    slope0 = float(amap.apply(np.float32(1e-4))) / 1e-4
    assert math.isclose(slope0, amap.scale, rel_tol=1e-3)  # the resolution near zero
    assert np.all(np.abs(y) <= 1.0)


def test_the_identity_is_bit_for_bit():
    a = np.random.default_rng(0).uniform(-1, 1, 1000).astype(np.float32)
    assert np.array_equal(IDENTITY.apply(a), a) and IDENTITY.is_identity
    assert np.array_equal(ActionMap("cubic", 1.0).apply(a), a)
    assert parse_action_map(None, "x") == IDENTITY


# -- the safe format, the compiled path, ONNX and the benchmark --------------------------------


@pytest.fixture(scope="module", params=SOURCES, ids=[p.name for p in SOURCES])
def source(request):
    meta, policy, norm = read_agent(request.param)
    obs = _observations(meta.observation_space)
    x = norm.apply(obs).astype(np.float32) if norm is not None else obs
    sb3, _ = policy.predict(x, deterministic=True)
    return request.param, meta, policy, norm, obs, sb3


def _mapped_copy(source, amap: ActionMap, out: Path) -> Path:
    _, meta, policy, norm, _, _ = source
    return export_agent(
        policy, meta.algo, out, env_id=meta.env_id, env_kwargs=meta.env_kwargs,
        normalization=norm, num_timesteps=meta.num_timesteps, action_map=amap,
    )  # fmt: skip


@pytest.mark.parametrize("amap", MAPS, ids=str)
def test_the_map_round_trips_through_every_path(source, amap, tmp_path):
    path, meta0, _, _, obs, sb3 = source
    out = _mapped_copy(source, amap, tmp_path / "agent")
    raw = json.loads((out / AGENT_FILE).read_text())
    assert raw["action_map"] == amap.to_json() and raw["format_version"] == 2
    meta, state, norm = read_agent_files(out)
    assert meta.action_map == amap
    compiled = agent_policy(meta, state, norm, "test")
    got, _ = compiled.predict(obs)
    # one place: the compiled path's mapped actions are the map of its unmapped ones, to the bit
    plain = agent_policy(meta0, *read_agent_files(path)[1:], "test")
    unmapped, _ = plain.predict(obs)
    assert np.array_equal(got, amap.apply(unmapped))
    # SB3's actions through the map, to float32 rounding
    bound = rounding_bound(compiled.actor, obs.reshape(len(obs), -1))
    expected = amap.apply(sb3)
    assert np.all(np.abs(got - expected) <= bound)
    assert np.max(np.abs(got - expected)) < 1e-4
    # ONNX: the graph applies the map itself
    report = export_onnx(compiled, tmp_path / "agent.onnx")
    session = ort.InferenceSession(report["onnx"], providers=["CPUExecutionProvider"])
    onnx_actions = session.run(None, {INPUT_NAME: obs})[0]
    assert np.all(np.abs(onnx_actions - got) <= bound)
    assert np.all(np.abs(onnx_actions - expected) <= bound)
    props = session.get_modelmeta().custom_metadata_map
    assert json.loads(props["action_map"]) == amap.to_json()
    # the benchmark's loader (load_policy in a family level's env)
    spec = resolve_policy(str(out))
    family = next(iter(FAMILIES.values()))
    level = family.levels[0]
    bench = spec.build(family, level, _acting_config(spec, family, level))
    bench_actions, _ = bench.predict(obs)
    assert np.array_equal(bench_actions, got)


def test_an_agent_without_a_map_is_written_and_read_as_before(source, tmp_path):
    path, meta0, policy, norm, obs, _ = source
    out = export_agent(
        policy, meta0.algo, tmp_path / "agent", env_id=meta0.env_id, env_kwargs=meta0.env_kwargs,
        normalization=norm, num_timesteps=meta0.num_timesteps,
    )  # fmt: skip
    raw = json.loads((out / AGENT_FILE).read_text())
    assert raw["format_version"] == 1 and "action_map" not in raw
    assert read_agent_files(path)[0].action_map == IDENTITY
    a, _ = agent_policy(*read_agent_files(out), "test").predict(obs)
    b, _ = agent_policy(*read_agent_files(path), "test").predict(obs)
    assert np.array_equal(a, b)


@pytest.mark.parametrize(
    ("entry", "field"),
    [
        ({"kind": "quadratic", "scale": 0.1}, "action_map.kind"),
        ({"scale": 0.1}, "action_map.kind"),
        ({"kind": "linear", "scale": 0.0}, "action_map.scale"),
        ({"kind": "cubic", "scale": -0.02}, "action_map.scale"),
        ({"kind": "linear", "scale": 1.5}, "action_map.scale"),
        ({"kind": "linear", "scale": float("nan")}, "action_map.scale"),
        ({"kind": "linear", "scale": "0.1"}, "action_map.scale"),
        ({"kind": "linear", "scale": True}, "action_map.scale"),
        ({"kind": "linear", "scale": 0.1, "offset": 0.0}, "action_map"),
        ("cubic", "action_map"),
    ],
)
def test_a_bad_map_in_an_agent_file_is_refused_in_one_line(entry, field, tmp_path):
    out = shutil.copytree(DATA / "td3", tmp_path / "td3")
    meta = json.loads((out / AGENT_FILE).read_text())
    meta["format_version"], meta["action_map"] = 2, entry
    (out / AGENT_FILE).write_text(json.dumps(meta))  # NaN is written as JSON's NaN
    with pytest.raises(ValueError) as info:
        read_agent_files(out)
    message = str(info.value)
    assert "\n" not in message
    assert str(out / AGENT_FILE) in message and f"{field}:" in message
    with pytest.raises(ValueError, match="action_map"):
        load_policy(out)


def test_a_format_version_beyond_this_reader_is_refused(tmp_path):
    out = shutil.copytree(DATA / "td3", tmp_path / "td3")
    meta = json.loads((out / AGENT_FILE).read_text())
    meta["format_version"] = FORMAT_VERSION + 1
    (out / AGENT_FILE).write_text(json.dumps(meta))
    with pytest.raises(ValueError, match=f"format_version {FORMAT_VERSION + 1} is not supported"):
        read_agent_files(out)


# -- residual agents ---------------------------------------------------------------------------


def _episode(policy, env_id: str, env_kwargs: dict, seed: int) -> tuple[np.ndarray, np.ndarray]:
    env = gym.make(env_id, **env_kwargs)
    obs, _ = env.reset(seed=seed)
    observations, actions = [obs], []
    done, start = False, True
    while not done:
        a, _ = policy.predict(obs[None], episode_start=np.array([start]), deterministic=True)
        obs, _, terminated, truncated, _ = env.step(a[0])
        observations.append(obs)
        actions.append(a[0])
        done, start = terminated or truncated, False
    env.close()
    return np.stack(observations), np.stack(actions)


@pytest.mark.parametrize("amap", [IDENTITY, ActionMap("cubic", 0.02)], ids=str)
def test_a_residual_agent_with_zero_correction_is_its_base_bit_for_bit(amap, tmp_path):
    meta, state, norm = read_agent_files(DATA / "sac_residual")
    # SAC's mean layer at zero: tanh(0) = 0, rescaled to the box's centre, 0; any map's f(0) = 0
    zeroed = {k: (np.zeros_like(v) if k.startswith("actor.mu.") else v) for k, v in state.items()}
    env_kwargs = {**meta.env_kwargs, "horizon": 60.0}  # shorter episodes, same test
    doc = agent_json(
        meta.algo, env_id=meta.env_id, env_kwargs=env_kwargs,
        policy_kwargs=meta.policy_kwargs, observation_space=meta.observation_space,
        action_space=meta.action_space, num_timesteps=meta.num_timesteps,
        residual=meta.residual, residual_scale=meta.residual_scale, action_map=amap,
    )  # fmt: skip
    out = write_agent_files(tmp_path / "zero", doc, zeroed, norm)
    env = acting_env(meta.env_id, env_kwargs)
    agent = load_policy(out, env.config)
    base = make_base_policy(meta.residual, env.config)
    for seed in (0, 7):
        obs_a, act_a = _episode(agent, meta.env_id, env_kwargs, seed)
        obs_b, act_b = _episode(base, meta.env_id, env_kwargs, seed)
        assert np.array_equal(act_a, act_b.astype(np.float32))
        assert np.array_equal(obs_a, obs_b)


# -- training and import -----------------------------------------------------------------------


@pytest.mark.parametrize("amap", MAPS[:2], ids=str)
def test_training_envs_step_the_mapped_actions(amap):
    rng = np.random.default_rng(2)
    wrapped = ActionMapVecEnv(SB3VecEnv(3, env_id="CMGSlew-v1", scenario="random"), amap)
    plain = SB3VecEnv(3, env_id="CMGSlew-v1", scenario="random")
    single = ActionMapWrapper(gym.make("CMGSlew-v1", scenario="random"), amap.kind, amap.scale)
    single_plain = gym.make("CMGSlew-v1", scenario="random")
    for venv in (wrapped, plain):
        venv.seed(5)
    obs_w, obs_p = wrapped.reset(), plain.reset()
    s_w, _ = single.reset(seed=5)
    s_p, _ = single_plain.reset(seed=5)
    for _ in range(20):
        a = rng.uniform(-1, 1, (3, 4)).astype(np.float32)
        wrapped.step_async(a)
        plain.step_async(amap.apply(a))
        obs_w, obs_p = wrapped.step_wait()[0], plain.step_wait()[0]
        assert np.array_equal(obs_w, obs_p)
        s_w = single.step(a[0])[0]
        s_p = single_plain.step(amap.apply(a[0]))[0]
        assert np.array_equal(s_w, s_p)
    assert not np.array_equal(amap.apply(a), a)  # the map did something


def test_a_zoo_run_records_its_map_outside_the_residual(tmp_path):
    params = tmp_path / "CMGSlew-v1"
    params.mkdir()
    (params / "args.yml").write_text(yaml.safe_dump({"env": "CMGSlew-v1", "algo": "ppo"}))
    wrappers = [
        {"training.residual.ResidualWrapper": {"base": "reference", "scale": 0.05}},
        {"training.agents.action_map.ActionMapWrapper": {"kind": "cubic", "scale": 0.02}},
    ]
    (params / "config.yml").write_text(yaml.safe_dump({"env_wrapper": wrappers}))
    record = zoo_record(params)
    assert record.action_map == {"kind": "cubic", "scale": 0.02}
    assert record.residual == "reference" and record.residual_scale == 0.05
    (params / "config.yml").write_text(yaml.safe_dump({"env_wrapper": wrappers[::-1]}))
    with pytest.raises(ValueError, match="outermost"):
        zoo_record(params)


# -- the cluster from YAML ---------------------------------------------------------------------


def _spec(tmp_path: Path, **hp) -> TrainSpec:
    path = tmp_path / "config.yml"
    path.write_text(yaml.safe_dump({"CMGSlew-v1": {"n_timesteps": 1000, **hp}}))
    env_id, read = read_env_config(path)
    return TrainSpec.from_hyperparams("ppo", read, env_id=env_id)


def test_a_cluster_set_from_yaml_equals_the_one_built_in_python(tmp_path):
    fields = {"max_gimbal_rate": 0.05, "wheel_momentum": 600.0, "pyramid_angle": 0.3}
    spec = _spec(
        tmp_path,
        env_kwargs={"scenario": "random", "cluster": fields},
        action_map="dict(kind='cubic', scale=0.02)",
    )
    python = CMGCluster(max_gimbal_rate=0.05, wheel_momentum=600.0, pyramid_angle=0.3)
    assert spec.action_map == ActionMap("cubic", 0.02)
    assert spec.env_kwargs["cluster"] == fields  # recorded as given: JSON
    train_env, eval_env = make_env(spec, 2, 0), make_eval_env(spec, 2)
    for venv in (train_env, eval_env):
        assert venv.unwrapped.config.cluster == python
        assert venv.unwrapped.venv.max_gimbal_rate == 0.05
    # the run's training env steps the mapped actions in that cluster
    plain = SB3VecEnv(2, env_id="CMGSlew-v1", **{**spec.env_kwargs, "cluster": python})
    plain.seed(0)
    plain.reset()
    train_env.reset()
    a = np.full((2, 4), 0.5, dtype=np.float32)
    train_env.step_async(a)
    plain.step_async(spec.action_map.apply(a))
    assert np.array_equal(train_env.step_wait()[0], plain.step_wait()[0])
    for venv in (train_env, eval_env, plain):
        venv.close()
    assert acting_env("CMGSlew-v1", spec.env_kwargs).config.cluster == python
    # and the default of the registered id is unchanged
    assert gym.make("CMGSlew-v1").unwrapped.config.cluster == CMGCluster()
    assert CMGCluster().max_gimbal_rate == 2.0


@pytest.mark.parametrize(
    ("hp", "message"),
    [
        ({"env_kwargs": {"cluster": {"max_gimbal_rat": 0.05}}}, "cluster.max_gimbal_rat:"),
        ({"env_kwargs": {"cluster": {"max_gimbal_rate": 0.0}}}, "cluster.max_gimbal_rate:"),
        ({"env_kwargs": {"cluster": {"pyramid_angle": "15"}}}, "cluster.pyramid_angle:"),
        ({"action_map": {"kind": "cubic", "scale": 2}}, "config: action_map.scale:"),
        ({"action_map": "dict(kind='exp', scale=0.1)"}, "config: action_map.kind:"),
    ],
)
def test_config_errors_name_the_field(hp, message, tmp_path):
    with pytest.raises(ValueError) as info:
        _spec(tmp_path, **hp)
    assert message in str(info.value) and "\n" not in str(info.value)


def test_obs_normalization_is_untouched_by_the_map(source, tmp_path):
    # the map acts on actions only: a mapped copy keeps the source's statistics
    _, _, _, norm, _, _ = source
    out = _mapped_copy(source, ActionMap("linear", 0.5), tmp_path / "agent")
    got = read_agent_files(out)[2]
    assert (got is None) == (norm is None)
    if isinstance(norm, ObsNormalization):
        assert np.array_equal(got.mean, norm.mean) and np.array_equal(got.var, norm.var)


# -- a training run, its import and RLlib --------------------------------------------------------


def test_a_run_with_a_map_records_it_and_its_agents_act_with_it(tmp_path):
    from training.agents.convert import convert
    from training.learning.train import train

    config = tmp_path / "ppo.yml"
    hp = {
        "n_timesteps": 256, "n_envs": 2, "policy": "MlpPolicy", "n_steps": 64,
        "batch_size": 64, "n_epochs": 1, "normalize": "dict(norm_obs=True, norm_reward=False)",
        "policy_kwargs": "dict(net_arch=[8, 8])", "action_map": {"kind": "cubic", "scale": 0.02},
        "env_kwargs": {"scenario": "random", "horizon": 10.0,
                       "cluster": {"max_gimbal_rate": 0.5}},
    }  # fmt: skip
    config.write_text(yaml.safe_dump({"CMGSlew-v1": hp}))
    run = tmp_path / "run"
    summary = train(
        "ppo", config=config, out=run, eval_episodes=1, eval_every=128, progress=False, command="t"
    )
    amap = {"kind": "cubic", "scale": 0.02}
    assert summary["action_map"] == amap
    assert json.loads((run / "run.json").read_text())["action_map"] == amap
    for agent in (run, run / "best"):
        assert json.loads((agent / AGENT_FILE).read_text())["action_map"] == amap
    meta, policy, norm = read_agent(run)
    assert meta.env_kwargs["cluster"] == {"max_gimbal_rate": 0.5}
    obs = _observations(meta.observation_space, 256)
    sb3, _ = policy.predict(norm.apply(obs).astype(np.float32), deterministic=True)
    acting = load_policy(run)
    assert acting.env_mismatch == {}
    got, _ = acting.predict(obs)
    bound = rounding_bound(acting.actor, obs)
    assert np.all(np.abs(got - ActionMap("cubic", 0.02).apply(sb3)) <= bound)
    # the SB3 import reads the map from run.json and checks the mapped actions
    report = convert(run, tmp_path / "converted", trust=True)
    assert report["action_map"] == amap
    converted, _ = load_policy(tmp_path / "converted").predict(obs)
    assert np.array_equal(converted, got)


@pytest.mark.parametrize("num_envs", [None, 3])
def test_rllib_envs_step_the_mapped_actions(num_envs):
    from training.learning.rllib import MappedEnv, ppo_config

    amap = ActionMap("cubic", 0.02)
    kwargs = {"scenario": "random"}
    # what RLlib's env runners are given, and call with the env config (+ num_envs)
    config = ppo_config("CMGSlew-v1", kwargs, action_map=amap)
    assert config.env is MappedEnv
    creator = config.env
    kwargs = dict(config.env_config)
    n = num_envs or 1
    if num_envs is None:
        mapped, plain = creator(dict(kwargs)), gym.make("CMGSlew-v1", scenario="random")
    else:
        mapped = creator({**kwargs, "num_envs": n})
        plain = gym.make_vec(
            "CMGSlew-v1", num_envs=n, vectorization_mode="vector_entry_point", scenario="random"
        )
    obs_m, _ = mapped.reset(seed=3)
    obs_p, _ = plain.reset(seed=3)
    rng = np.random.default_rng(4)
    for _ in range(10):
        a = rng.uniform(-1, 1, (n, 4) if num_envs else 4).astype(np.float32)
        obs_m, obs_p = mapped.step(a)[0], plain.step(amap.apply(a))[0]
        assert np.array_equal(obs_m, obs_p)


def test_the_zoo_wrapper_form_of_the_map_is_read_by_train(tmp_path):
    residual = {"training.residual.ResidualWrapper": {"base": "reference", "scale": 0.05}}
    mapped = {"training.agents.action_map.ActionMapWrapper": {"kind": "linear", "scale": 0.1}}
    spec = _spec(tmp_path, env_wrapper=[residual, mapped])
    assert spec.action_map == ActionMap("linear", 0.1) and spec.residual == "reference"
    assert _spec(tmp_path, env_wrapper=[mapped]).action_map == ActionMap("linear", 0.1)
    with pytest.raises(ValueError, match="last"):
        _spec(tmp_path, env_wrapper=[mapped, residual])
    with pytest.raises(ValueError, match="given twice"):
        _spec(tmp_path, env_wrapper=[mapped], action_map={"kind": "linear", "scale": 0.1})


def test_init_from_refuses_an_agent_with_another_map(source, tmp_path):
    from training.learning.train import _initial_agent

    path = source[0]
    if path.name != "ppo_v1_s0":
        pytest.skip("one PPO agent is enough")
    out = _mapped_copy(source, ActionMap("cubic", 0.02), tmp_path / "agent")
    hp = yaml.safe_load((Path(__file__).parent.parent / "training/configs/ppo_v1.yml").read_text())
    config = hp["CMGSlew-v1"]
    plain = TrainSpec.from_hyperparams("ppo", config, env_id="CMGSlew-v1")
    with pytest.raises(ValueError, match="--init-from: .* action map"):
        _initial_agent(out, "ppo", plain, 0)
    # the identity however written is the identity: no map and cubic at scale 1 agree
    same = TrainSpec.from_hyperparams(
        "ppo", {**config, "action_map": {"kind": "cubic", "scale": 1.0}}, env_id="CMGSlew-v1"
    )
    assert _initial_agent(path, "ppo", same, 0).record["path"] == str(path)
    mapped = TrainSpec.from_hyperparams(
        "ppo", {**config, "action_map": {"kind": "cubic", "scale": 0.02}}, env_id="CMGSlew-v1"
    )
    assert _initial_agent(out, "ppo", mapped, 0).record["path"] == str(out)

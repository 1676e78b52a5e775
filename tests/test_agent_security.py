"""Agents that load without running anyone's code: the safe format, the manifest, what
needs trust, loader errors that name the file, and agents refused in a foreign env."""

from __future__ import annotations

import base64
import json
import pickle
import shutil
import warnings
import zipfile
from pathlib import Path

import numpy as np
import pytest
from stable_baselines3.common.vec_env import VecNormalize

from baselines.evaluation import evaluate
from cmg_gym.cli import main
from cmg_gym.config import SlewConfig
from training.agents.format import ALGOS, model_exporter, verify_manifest, write_manifest
from training.agents.inference import rounding_bound
from training.agents.loading import (
    PRETRAINED_DIR,
    EnvMismatchWarning,
    UnsafeAgentWarning,
    load_agent,
    load_policy,
    shipped_agents,
    trained_env,
)
from training.agents.memory import Memory
from training.learning.residual import ResidualPolicy, combine
from training.learning.vec_env import SB3VecEnv

TEST_AGENTS = Path(__file__).parent / "data" / "agents"
"""Retired agents kept as test data (CMGSlew-v0: SAC, TD3, residual SAC), with a manifest."""

ENV_ID = "CMGSlew-v0"
ENV_KWARGS = {"scenario": "paper_yaw_offset", "horizon": 20.0}
CONFIG = SlewConfig(**ENV_KWARGS)


def make_agent(path: Path, algo: str = "ppo", residual: str | None = None):
    """An untrained SB3 agent with non-trivial observation statistics, saved in SB3's
    format (model.zip, vecnormalize.pkl, run.json) and in the safe one beside it."""
    venv = VecNormalize(SB3VecEnv(2, **ENV_KWARGS), norm_reward=False)
    kwargs = {"policy_kwargs": {"net_arch": [16, 16]}, "seed": 0, "device": "cpu"}
    if algo != "ppo":
        kwargs["buffer_size"] = 100
    model = ALGOS[algo]("MlpPolicy", venv, **kwargs)
    venv.seed(3)
    venv.reset()
    rng = np.random.default_rng(0)
    for _ in range(30):
        venv.step(rng.uniform(-1, 1, (2, 4)).astype(np.float32))
    path.mkdir(parents=True)
    model.save(path / "model.zip")
    venv.save(path / "vecnormalize.pkl")
    scale = 0.05 if residual else None
    run = {"algo": algo, "env_id": ENV_ID, "env_kwargs": ENV_KWARGS, "residual": residual}
    (path / "run.json").write_text(json.dumps({**run, "residual_scale": scale}))
    model_exporter(algo, ENV_ID, ENV_KWARGS, residual, scale)(model, path)
    return model, venv


@pytest.fixture(scope="module")
def agent(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("agents") / "ppo"
    make_agent(path)
    return path


def _copy(src: Path, dest: Path, sb3: bool = True, safe: bool = True) -> Path:
    dest.mkdir(parents=True)
    for f in src.iterdir():
        is_sb3 = f.suffix in (".zip", ".pkl")
        if (is_sb3 and sb3) or (not is_sb3 and f.name == "run.json") or (safe and not is_sb3):
            shutil.copy(f, dest / f.name)
    return dest


def _observations(n: int = 64) -> np.ndarray:
    low, high = CONFIG.observation_bounds
    return np.random.default_rng(1).uniform(low, high, (n, len(low))).astype(np.float32)


# -- the safe format acts as the SB3 model --------------------------------------------------


@pytest.mark.parametrize("algo", ["ppo", "sac", "td3"])
def test_safe_agent_acts_as_the_sb3_model(tmp_path, algo):
    model, venv = make_agent(tmp_path / algo, algo)
    obs = _observations()
    expected, _ = model.predict(venv.normalize_obs(obs).astype(np.float32), deterministic=True)
    expected = np.clip(expected, -1, 1)
    safe = load_policy(tmp_path / algo, CONFIG)
    got, _ = safe.predict(obs)
    # Another forward pass (training.agents.inference): equal to float32 rounding (test_inference.py)
    assert np.all(np.abs(got - expected) <= rounding_bound(safe.actor, obs))
    assert not safe.metadata.trusted and safe.metadata.num_timesteps == model.num_timesteps
    one, _ = safe.predict(obs[0])
    assert one.shape == (4,)
    np.testing.assert_array_equal(one, got[0])
    with pytest.warns(UnsafeAgentWarning):
        trusted = load_policy(tmp_path / algo / "model.zip", CONFIG, trust=True)
    assert trusted.metadata.trusted
    np.testing.assert_array_equal(trusted.predict(obs)[0], got)


def test_residual_agent_adds_its_base_policy(tmp_path):
    from baselines.reference import ReferencePolicy

    make_agent(tmp_path / "res", "sac", residual="reference")
    policy = load_policy(tmp_path / "res", CONFIG)
    assert isinstance(policy, ResidualPolicy) and policy.scale == 0.05
    obs = _observations(8)
    base = ReferencePolicy.for_config(CONFIG, null_motion=True)
    a_base, _ = base.predict(obs, episode_start=np.ones(8, dtype=bool))
    a_rl, _ = policy.agent.predict(obs)
    got, _ = policy.predict(obs, episode_start=np.ones(8, dtype=bool))
    np.testing.assert_array_equal(got, combine(a_base, a_rl, 0.05))


@pytest.mark.parametrize("root", [PRETRAINED_DIR, TEST_AGENTS], ids=["shipped", "test agents"])
def test_shipped_agents_are_safe_and_match_their_manifest(root):
    agents = shipped_agents(root)
    names = {p.name for p in agents}
    # the retired CMGSlew-v0 agents kept as test data: every algorithm and a residual agent
    v0 = {"sac", "sac_residual", "td3"} if root == TEST_AGENTS else set()
    assert v0 <= names and (root == TEST_AGENTS or "ppo_v1_s0" in names)
    listed = json.loads((root / "MANIFEST.json").read_text())["files"]
    obs_size = {"CMGSlew-v0": 18, "CMGSlew-v1": 32, "CMGSteering-v0": 45}
    for path in agents:
        assert verify_manifest(path)
        assert not list(path.glob("*.zip")) and not list(path.glob("*.pkl")), path
        assert {f"{path.name}/agent.json", f"{path.name}/policy.safetensors"} <= set(listed)
        meta, _, norm = load_agent(path)
        if path.name in v0:
            assert meta.env_id == ENV_ID and meta.env_kwargs["scenario"] == "paper_yaw_offset"
        # a memory agent's network (and its statistics) sees the memory's slots of observations
        slots = Memory(meta.memory).slots if meta.memory else 1
        assert norm is not None and norm.mean.shape == (slots * obs_size[meta.env_id],)
        summary = json.loads((path / "summary.json").read_text())
        run = json.loads((path / "run.json").read_text())
        assert summary["env_id"] == meta.env_id == run["env_id"]


# -- nothing runs on a default load path ----------------------------------------------------


class Payload:
    """Unpickling this runs ``exec``: it writes ``marker``."""

    def __init__(self, marker: Path) -> None:
        self.marker = str(marker)

    def __reduce__(self):
        return (exec, (f"import pathlib; pathlib.Path({self.marker!r}).write_text('pwned')",))


def _poison(agent_dir: Path, zip_marker: Path, pkl_marker: Path) -> None:
    """Put a malicious ``:serialized:`` entry into the model zip's ``data`` JSON and make
    ``vecnormalize.pkl`` a malicious pickle, as SB3 load paths would meet them."""
    for zip_path in agent_dir.rglob("*.zip"):
        with zipfile.ZipFile(zip_path) as zf:
            members = {n: zf.read(n) for n in zf.namelist()}
        data = json.loads(members["data"])
        blob = base64.b64encode(pickle.dumps(Payload(zip_marker))).decode()
        data["payload"] = {":type:": "<class 'object'>", ":serialized:": blob}
        members["data"] = json.dumps(data).encode()
        with zipfile.ZipFile(zip_path, "w") as zf:
            for name, content in members.items():
                zf.writestr(name, content)
    for pkl in agent_dir.rglob("*vecnormalize*.pkl"):
        pkl.write_bytes(pickle.dumps(Payload(pkl_marker)))


@pytest.fixture
def poisoned(agent, tmp_path):
    """``sb3``: SB3 files only (with a checkpoint); ``both``: safe files beside them."""
    markers = (tmp_path / "zip_ran", tmp_path / "pickle_ran")
    sb3 = _copy(agent, tmp_path / "sb3", safe=False)
    ckpt = sb3 / "checkpoints"
    ckpt.mkdir()
    shutil.copy(sb3 / "model.zip", ckpt / "model_100_steps.zip")
    shutil.copy(sb3 / "vecnormalize.pkl", ckpt / "model_vecnormalize_100_steps.pkl")
    both = _copy(agent, tmp_path / "both")
    for d in (sb3, both):
        _poison(d, *markers)
    return {"sb3": sb3, "both": both, "markers": markers, "tmp": tmp_path}


def _default_load(case: str, p: dict) -> int | None:
    sb3, both, out = p["sb3"], p["both"], p["tmp"] / "out"
    argv = ["--episodes", "1", "--no-progress"]
    if case == "dir":
        load_policy(sb3, CONFIG)
    elif case == "zip":
        load_policy(sb3 / "model.zip", CONFIG)
    elif case == "checkpoint zip":
        load_policy(sb3 / "checkpoints" / "model_100_steps.zip", CONFIG)
    elif case == "safe dir beside sb3 files":
        load_policy(both, CONFIG)
        load_policy(both, None)
    elif case == "cli evaluate dir":
        return main(["evaluate", "--policy", str(sb3), *argv])
    elif case == "cli evaluate zip":
        return main(["evaluate", "--policy", str(sb3 / "model.zip"), *argv])
    elif case == "cli evaluate safe dir":
        return main(["evaluate", "--policy", str(both), *argv])
    elif case == "cli compare":
        return main(["compare", "--agent", str(sb3), "--out", str(out), *argv])
    return None


DEFAULT_PATHS = [
    "dir",
    "zip",
    "checkpoint zip",
    "safe dir beside sb3 files",
    "cli evaluate dir",
    "cli evaluate zip",
    "cli evaluate safe dir",
    "cli compare",
]


@pytest.mark.parametrize("case", DEFAULT_PATHS)
def test_default_load_paths_run_no_code(poisoned, case, capsys):
    refused = "safe dir" not in case
    if case.startswith("cli"):
        assert _default_load(case, poisoned) == (2 if refused else 0)
        err = capsys.readouterr().err
        if refused:
            assert "can run arbitrary code" in err and "--trust" in err
    elif refused:
        with pytest.raises(ValueError, match="can run arbitrary code.*trust=True"):
            _default_load(case, poisoned)
    else:
        _default_load(case, poisoned)
    for marker in poisoned["markers"]:
        assert not marker.exists(), f"{case}: {marker.name}"


@pytest.mark.parametrize("target", ["dir", "zip", "checkpoint zip"])
def test_trust_loads_sb3_files_with_a_warning(poisoned, target):
    """The same files do run their payloads when trusted: what the default refuses."""
    sb3 = poisoned["sb3"]
    path = {
        "dir": sb3,
        "zip": sb3 / "model.zip",
        "checkpoint zip": sb3 / "checkpoints" / "model_100_steps.zip",
    }[target]
    with pytest.warns(UnsafeAgentWarning, match="can run arbitrary code"):
        with pytest.raises(ValueError, match="vecnormalize.*holds a NoneType"):
            load_policy(path, CONFIG, trust=True)
    assert all(m.exists() for m in poisoned["markers"])


def test_cli_trust_flag_warns(agent, tmp_path, capsys):
    sb3 = _copy(agent, tmp_path / "sb3", safe=False)
    argv = ["evaluate", "--policy", str(sb3), "--episodes", "1", "--no-progress"]
    assert main(argv) == 2
    with pytest.warns(UnsafeAgentWarning):
        assert main([*argv, "--trust"]) == 0
    assert "policy " in capsys.readouterr().out


# -- the manifest ------------------------------------------------------------------------------


@pytest.fixture
def shipped_copy(tmp_path) -> Path:
    root = tmp_path / "pretrained"
    root.mkdir()
    shutil.copytree(TEST_AGENTS / "td3", root / "td3")
    write_manifest(root)
    assert load_policy(root / "td3", SlewConfig(scenario="paper"))
    return root


@pytest.mark.parametrize("name", ["policy.safetensors", "normalization.json", "agent.json"])
def test_manifest_mismatch_names_the_file(shipped_copy, name):
    f = shipped_copy / "td3" / name
    data = bytearray(f.read_bytes())
    data[len(data) // 2] ^= 0x01
    f.write_bytes(bytes(data))
    with pytest.raises(ValueError, match=f"{name} does not match its SHA-256"):
        load_policy(shipped_copy / "td3", SlewConfig(scenario="paper"))


def test_manifest_missing_or_unlisted_files(shipped_copy):
    (shipped_copy / "td3" / "summary.json").unlink()
    with pytest.raises(ValueError, match="summary.json is listed in MANIFEST.json but missing"):
        load_policy(shipped_copy / "td3", None)
    shutil.copytree(TEST_AGENTS / "sac", shipped_copy / "sac")
    with pytest.raises(ValueError, match="sac is not listed in"):
        load_policy(shipped_copy / "sac", None)


# -- loader errors name the file -------------------------------------------------------------


def _truncate(f: Path) -> None:
    f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])


def _rezip(f: Path, drop: str | None = None, garbage: str | None = None) -> None:
    with zipfile.ZipFile(f) as zf:
        members = {n: zf.read(n) for n in zf.namelist() if n != drop}
    if garbage is not None:
        members[garbage] = b"not a torch file"
    with zipfile.ZipFile(f, "w") as zf:
        for name, content in members.items():
            zf.writestr(name, content)


def _edit_json(f: Path, edit) -> None:
    data = json.loads(f.read_text())
    edit(data)
    f.write_text(json.dumps(data))


def _wrong_shape_pickle(f: Path) -> None:
    with f.open("rb") as fh:
        vn = pickle.load(fh)
    vn.obs_rms.mean = vn.obs_rms.mean[:17]
    vn.class_attributes, vn.returns = {}, None  # dropped by __getstate__, needed to pickle again
    with f.open("wb") as fh:
        pickle.dump(vn, fh)


def _set_arch(data: dict) -> None:
    data["policy_kwargs"]["net_arch"] = [8]


def _set_activation(data: dict) -> None:
    data["policy_kwargs"]["activation_fn"] = "os.system"


def _short_mean(data: dict) -> None:
    data["mean"] = data["mean"][:17]


BROKEN = {
    # case: (SB3 files (trusted) or safe files, the file to break, how, error pattern)
    "truncated zip in a run dir": ("sb3", "model.zip", _truncate, r"model.zip (is not a zip|has no .*truncated)"),
    "zip without data": ("sb3", "model.zip", lambda f: _rezip(f, drop="data"), r"model.zip has no 'data'"),
    "garbage policy.pth": ("sb3", "model.zip", lambda f: _rezip(f, garbage="policy.pth"), r"model.zip: its 'policy.pth' is not a readable torch file"),
    "run.json a list": ("sb3", "run.json", lambda f: f.write_text("[1, 2]"), r"run.json must hold a JSON object"),
    "run.json not JSON": ("sb3", "run.json", lambda f: f.write_text("{algo: ppo"), r"run.json is not valid JSON"),
    "vecnormalize of the wrong shape": ("sb3", "vecnormalize.pkl", _wrong_shape_pickle, r"vecnormalize.pkl has statistics of shape \(17,\)"),
    "agent.json a list": ("safe", "agent.json", lambda f: f.write_text("[]"), r"agent.json must hold a JSON object"),
    "agent.json not JSON": ("safe", "agent.json", lambda f: f.write_bytes(b"\xff{"), r"agent.json is not valid JSON"),
    "garbage weights file": ("safe", "policy.safetensors", lambda f: f.write_bytes(b"garbage!" * 4), r"policy.safetensors is not a readable safetensors file"),
    "truncated weights file": ("safe", "policy.safetensors", _truncate, r"policy.safetensors is not a readable safetensors file"),
    "weights of another architecture": ("safe", "agent.json", lambda f: _edit_json(f, _set_arch), r"policy.safetensors does not fit the architecture"),
    "a class outside the allowlist": ("safe", "agent.json", lambda f: _edit_json(f, _set_activation), r"agent.json: activation_fn must be one of"),
    "normalization of the wrong shape": ("safe", "normalization.json", lambda f: _edit_json(f, _short_mean), r"normalization.json: 'mean' has shape \(17,\)"),
    "normalization not JSON": ("safe", "normalization.json", lambda f: f.write_text("nan nan"), r"normalization.json is not valid JSON"),
}  # fmt: skip


@pytest.mark.parametrize("case", list(BROKEN))
def test_broken_files_give_value_errors_naming_them(agent, tmp_path, case):
    kind, name, breaks, pattern = BROKEN[case]
    d = _copy(agent, tmp_path / "agent", sb3=kind == "sb3", safe=kind == "safe")
    breaks(d / name)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UnsafeAgentWarning)
        with pytest.raises(ValueError, match=pattern):
            load_policy(d, CONFIG, trust=kind == "sb3")


# -- an agent acts in the env it was trained in -----------------------------------------------


@pytest.mark.parametrize(
    "kwargs",
    [{"omega_bound": 2.0}, {"horizon": 30.0}, {"dt": 0.25}, {"singularity_weight": 1.0}],
    ids=lambda k: next(iter(k)),
)
def test_env_kwargs_mismatch_is_refused_or_allowed_with_a_warning(agent, kwargs):
    key = next(iter(kwargs))
    config = SlewConfig(**{**ENV_KWARGS, **kwargs})
    with pytest.raises(ValueError, match=f"trained in another env.*{key}.*allow_env_mismatch"):
        load_policy(agent, config)
    with pytest.warns(EnvMismatchWarning, match=key):
        policy = load_policy(agent, config, allow_env_mismatch=True)
    assert set(policy.env_mismatch) == {key}
    with pytest.warns(EnvMismatchWarning, match=key):
        load_policy(agent, config, allow_env_mismatch=[key])
    with pytest.raises(ValueError, match=key):
        load_policy(agent, config, allow_env_mismatch=["attitude_weight"])


def test_scenario_may_differ_and_the_default_is_the_training_env(agent):
    with warnings.catch_warnings():
        warnings.simplefilter("error", EnvMismatchWarning)
        policy = load_policy(agent, SlewConfig(scenario="random", horizon=20.0))
        assert policy.env_mismatch == {}
        load_policy(agent)  # no config: the training env itself
    with pytest.raises(ValueError, match="env id"):
        load_policy(agent, CONFIG, env_id="NoSuchEnv-v0")
    assert trained_env(agent) == (ENV_ID, ENV_KWARGS)


def test_cli_evaluates_an_agent_in_its_training_env(agent, tmp_path, capsys):
    path = tmp_path / "eval.json"
    base = ["evaluate", "--policy", str(agent), "--episodes", "2", "--no-progress"]
    assert main([*base, "--json", str(path)]) == 0
    data = json.loads(path.read_text())
    assert data["env_id"] == ENV_ID and data["scenario"] == "paper_yaw_offset"
    assert data["env_kwargs"] == {"horizon": 20.0}
    direct = evaluate(load_policy(agent), "paper_yaw_offset", 2, 0, {"horizon": 20.0}, False)
    assert data["episodes"] == json.loads(json.dumps(direct.episodes))
    # The scenario is meant to vary; a kwarg equal to the training one is no mismatch.
    argv = [*base, "--scenario", "paper", "--env-kwarg", "horizon=20", "--json", str(path)]
    with warnings.catch_warnings():
        warnings.simplefilter("error", EnvMismatchWarning)
        assert main(argv) == 0
    assert json.loads(path.read_text())["scenario"] == "paper"
    # Another value needs the flag, and then warns.
    capsys.readouterr()
    assert main([*base, "--env-kwarg", "omega_bound=2"]) == 2
    err = capsys.readouterr().err
    assert "omega_bound (trained 1.0, here 2.0)" in err and "--allow-env-mismatch" in err
    with pytest.warns(EnvMismatchWarning, match="omega_bound"):
        assert main([*base, "--env-kwarg", "omega_bound=2", "--allow-env-mismatch"]) == 0


def test_convert_writes_the_safe_format_of_trusted_sb3_files(agent, tmp_path, capsys):
    from training.ship import convert

    d = _copy(agent, tmp_path / "old", safe=False)
    with pytest.raises(ValueError, match="can run arbitrary code"):
        load_policy(d, CONFIG)
    with pytest.raises(ValueError, match="can run arbitrary code.*--trust"):
        convert(d)
    assert not (d / "agent.json").exists()
    report = convert(d, trust=True, remove_sb3=True)
    assert report["actions_equal"] and report["removed"] == ["model.zip", "vecnormalize.pkl"]
    assert report["env_id"] == ENV_ID and report["env_kwargs"] == ENV_KWARGS
    assert "trusted" in capsys.readouterr().out
    obs = _observations()
    np.testing.assert_array_equal(
        load_policy(d, CONFIG).predict(obs)[0], load_policy(agent, CONFIG).predict(obs)[0]
    )

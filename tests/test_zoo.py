"""Agents trained outside ``cmg-gym train`` get in: an RL Baselines3 Zoo run (trained here
with ``python -m rl_zoo3.train``) through conversion, evaluation and a quick benchmark,
and every malformed Zoo or SB3 file giving a one-line error that names it."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
import yaml

from baselines.evaluation import evaluate
from cmg_gym.cli import main
from cmg_gym.config import SlewConfigV1, make_config
from training.agents.loading import UnsafeAgentWarning, load_policy, trained_env
from training.agents.residual import ResidualPolicy
from training.evaluation.benchmark import benchmark
from training.ship import convert

ENV_ID = "CMGSlew-v1"
ENV_KWARGS = {"scenario": "random", "horizon": 20.0}
CONFIG = {
    ENV_ID: {
        "n_timesteps": 2000,
        "policy": "MlpPolicy",
        "n_envs": 2,
        "normalize": "dict(norm_obs=True, norm_reward=True)",
        "n_steps": 64,
        "batch_size": 64,
        "n_epochs": 1,
        "policy_kwargs": "dict(net_arch=dict(pi=[16, 16], vf=[16, 16]))",
        "env_kwargs": ENV_KWARGS,
    }
}
EVAL = ["--episodes", "2", "--no-progress"]

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def zoo_run(tmp_path_factory) -> Path:
    """A Zoo run directory, ``logs/ppo/CMGSlew-v1_1``, of 2048 PPO steps."""
    root = tmp_path_factory.mktemp("zoo")
    conf = root / "small.yml"
    conf.write_text(yaml.safe_dump(CONFIG))
    cmd = [
        sys.executable, "-m", "rl_zoo3.train", "--gym-packages", "cmg_gym", "--env", ENV_ID,
        "--algo", "ppo", "-n", "2000", "--conf-file", str(conf), "--seed", "3",
        "--log-folder", str(root / "logs"), "--eval-freq", "-1", "--num-threads", "1",
    ]  # fmt: skip
    proc = subprocess.run(cmd, cwd=root, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    run = root / "logs" / "ppo" / f"{ENV_ID}_1"
    assert (run / f"{ENV_ID}.zip").is_file() and (run / ENV_ID / "vecnormalize.pkl").is_file()
    return run


def _copy(run: Path, dest: Path) -> Path:
    shutil.copytree(run, dest)
    return dest


def _cli_error(argv: list[str], capsys) -> str:
    """The one line ``cmg-gym`` prints for a refused command (exit code 2)."""
    capsys.readouterr()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UnsafeAgentWarning)
        assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("cmg-gym: ") and "\n" not in err, err
    return err


def test_zoo_run_converts_evaluates_and_benchmarks(zoo_run, tmp_path, capsys):
    zip_path = zoo_run / f"{ENV_ID}.zip"
    assert trained_env(zoo_run) == trained_env(zip_path) == (ENV_ID, ENV_KWARGS)
    # Untrusted: refused, with the command that converts it.
    err = _cli_error(["evaluate", "--policy", str(zip_path), *EVAL], capsys)
    assert "can run arbitrary code" in err and f"cmg-gym export {zip_path} --trust" in err
    # Trusted: evaluated in the env the Zoo recorded (the issue: it assumed CMGSlew-v0).
    trusted_json = tmp_path / "trusted.json"
    with pytest.warns(UnsafeAgentWarning):
        argv = ["evaluate", "--policy", str(zip_path), "--trust", "--json", str(trusted_json)]
        assert main([*argv, *EVAL]) == 0
    trusted = json.loads(trusted_json.read_text())
    assert trusted["env_id"] == ENV_ID and trusted["scenario"] == "random"
    assert trusted["env_kwargs"] == {"horizon": 20.0}
    # Converted to the safe format (and ONNX), then evaluated without trust: the same episodes.
    agent, onnx_path, report_path = tmp_path / "agent", tmp_path / "agent.onnx", tmp_path / "r.json"
    argv = ["export", str(zoo_run), "--trust", "--out", str(agent), "--onnx", str(onnx_path)]
    assert main([*argv, "--json", str(report_path)]) == 0
    report = json.loads(report_path.read_text())
    assert report["conversion"]["recorded_by"] == str(zoo_run / ENV_ID / "args.yml")
    assert report["conversion"]["num_timesteps"] == 2048 and report["onnx"]["output"] == "action"
    meta = json.loads((agent / "agent.json").read_text())
    assert (meta["env_id"], meta["env_kwargs"], meta["algo"]) == (ENV_ID, ENV_KWARGS, "ppo")
    assert (agent / "normalization.json").is_file()
    safe_json = tmp_path / "safe.json"
    assert main(["evaluate", "--policy", str(agent), "--json", str(safe_json), *EVAL]) == 0
    assert json.loads(safe_json.read_text())["episodes"] == trusted["episodes"]
    # A quick benchmark of the Zoo run itself, trusted, in its own env id.
    bench = tmp_path / "bench.json"
    argv = ["benchmark", "--family", "disturbance", "--policy", str(zoo_run), "--trust"]
    argv += ["--no-agents", "--quick", "--out", str(tmp_path / "b"), "--json", str(bench)]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UnsafeAgentWarning)
        assert main([*argv, *EVAL]) == 0
    rows = [r for r in json.loads(bench.read_text())["results"] if r["policy"] == zoo_run.name]
    assert len(rows) == 2 and all(r["status"] == "ok" and r["env_id"] == ENV_ID for r in rows)
    # Without --trust the benchmark's jobs for it fail, each saying why.
    untrusted = benchmark(["disturbance"], [str(zoo_run)], classical=(), agents=False,
                          episodes=1, quick=True, out=None, progress=False)  # fmt: skip
    assert all("can run arbitrary code" in r["error"] for r in untrusted["results"])


def test_a_plain_zip_needs_its_env_given(zoo_run, tmp_path, capsys):
    plain = tmp_path / "plain"
    plain.mkdir()
    shutil.copy(zoo_run / f"{ENV_ID}.zip", plain / "model.zip")
    shutil.copy(zoo_run / ENV_ID / "vecnormalize.pkl", plain / "vecnormalize.pkl")
    zip_path = plain / "model.zip"
    assert trained_env(zip_path) is None
    err = _cli_error(["evaluate", "--policy", str(zip_path), "--trust", *EVAL], capsys)
    assert f"{zip_path} records no env id" in err and "--env-id" in err
    err = _cli_error(["export", str(zip_path), "--trust", "--out", str(tmp_path / "a")], capsys)
    assert f"{zip_path} records no env" in err and "--env-kwarg" in err
    err = _cli_error(
        ["export", str(zip_path), "--trust", "--out", str(tmp_path / "a"), "--env-id",
         "CMGSlew-v0", "--env-kwarg", "scenario=random"], capsys,
    )  # fmt: skip
    assert "observation space is not that of CMGSlew-v0" in err and "shape (32,)" in err
    err = _cli_error(
        ["export", str(zip_path), "--trust", "--out", str(tmp_path / "a"), "--env-id", ENV_ID,
         "--env-kwarg", "scenario=random"], capsys,
    )  # fmt: skip
    assert "observation space" in err and "high[" in err  # the horizon is in the bounds
    argv = ["export", str(zip_path), "--trust", "--out", str(tmp_path / "a"), "--env-id", ENV_ID]
    argv += ["--env-kwarg", "scenario=random", "--env-kwarg", "horizon=20"]
    assert main(argv) == 0
    policy = load_policy(tmp_path / "a")
    assert policy.metadata.env_id == ENV_ID and policy.metadata.env_kwargs == ENV_KWARGS
    # Loaded directly (trusted), with the env given: the same agent.
    config = make_config(SlewConfigV1, ENV_KWARGS)
    with pytest.warns(UnsafeAgentWarning):
        direct = load_policy(zip_path, config, env_id=ENV_ID, trust=True)
    obs = np.random.default_rng(0).uniform(-1, 1, (50, 32)).astype(np.float32)
    np.testing.assert_array_equal(direct.predict(obs)[0], policy.predict(obs)[0])


def test_a_zoo_residual_run_becomes_a_residual_agent(zoo_run, tmp_path):
    run = _copy(zoo_run, tmp_path / "res")
    config = run / ENV_ID / "config.yml"
    hp = _zoo_config(config)
    hp["env_wrapper"] = [
        {"training.residual.ResidualWrapper": {"base": "reference", "scale": 0.05}}
    ]
    _write_zoo_config(config, hp)
    report = convert(run, tmp_path / "agent", trust=True)
    assert report["residual"] == "reference"
    meta = json.loads((tmp_path / "agent" / "agent.json").read_text())
    assert (meta["residual"], meta["residual_scale"]) == ("reference", 0.05)
    policy = load_policy(tmp_path / "agent")
    assert isinstance(policy, ResidualPolicy) and policy.scale == 0.05
    result = evaluate(policy, "random", 1, 0, {"horizon": 20.0}, False, env_id=ENV_ID)
    assert np.isfinite(result.aggregate["final_error_deg_median"])


# -- malformed files ---------------------------------------------------------------------------


def _zoo_config(path: Path) -> dict:
    from training.agents.sb3_files import read_zoo_yaml

    return read_zoo_yaml(path)


def _write_zoo_config(path: Path, data: dict) -> None:
    path.write_text(yaml.safe_dump(data))


def _drop(name: str):
    return lambda run: (run / ENV_ID / name).unlink()


def _edit(name: str, key: str, value):
    def edit(run: Path) -> None:
        path = run / ENV_ID / name
        data = _zoo_config(path)
        if value is None:
            data.pop(key)
        else:
            data[key] = value
        _write_zoo_config(path, data)

    return edit


def _python_tag(run: Path) -> None:
    marker = run / "ran"
    (run / ENV_ID / "config.yml").write_text(
        f"!!python/object/apply:os.system ['touch {marker}']\n"
    )


def _truncate(run: Path) -> None:
    f = run / f"{ENV_ID}.zip"
    f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])


MALFORMED = {
    # case: (how the run is broken, the error's pattern (after the file it names))
    "no config.yml": (_drop("config.yml"), "CMGSlew-v1/config.yml is missing"),
    "no args.yml": (_drop("args.yml"), "CMGSlew-v1/args.yml is missing"),
    "no env id": (_edit("args.yml", "env", None), "args.yml records no 'env'"),
    "an unknown env id": (_edit("args.yml", "env", "Pendulum-v1"), "env id: expected one of"),
    "an algo the format does not hold": (_edit("args.yml", "algo", "tqc"), "args.yml says the algo is 'tqc'"),
    "a python tag": (_python_tag, "config.yml is not YAML this loader admits: .*python/object/apply:os.system"),
    "a wrapper": (_edit("config.yml", "env_wrapper", "gymnasium.wrappers.ClipAction"), "config.yml: env_wrapper 'gymnasium.wrappers.ClipAction' changes"),
    "frame stacking": (_edit("config.yml", "frame_stack", 4), "config.yml: frame_stack 4 changes what the agent observes"),
    "normalize without statistics": (_drop("vecnormalize.pkl"), "has no VecNormalize statistics .*config.yml normalizes"),
    "a truncated zip": (_truncate, r"CMGSlew-v1.zip (is not a zip archive|has no 'data'.*truncated)"),
}  # fmt: skip


@pytest.mark.parametrize("case", list(MALFORMED))
def test_malformed_zoo_files_give_one_line_errors(zoo_run, tmp_path, case, capsys):
    breaks, pattern = MALFORMED[case]
    run = _copy(zoo_run, tmp_path / "run")
    breaks(run)
    for argv in (
        ["export", str(run), "--trust", "--out", str(tmp_path / "agent")],
        ["evaluate", "--policy", str(run), "--trust", *EVAL],
    ):
        err = _cli_error(argv, capsys)
        assert re.search(pattern, err), err
    assert not (tmp_path / "agent").exists() and not (run / "ran").exists()


def test_the_zoo_yaml_loader_admits_only_plain_data(tmp_path):
    from training.agents.sb3_files import _normalizes_obs, read_zoo_yaml

    path = tmp_path / "config.yml"
    path.write_text(
        "!!python/object/apply:collections.OrderedDict\n"
        "- - - train_freq\n    - !!python/tuple [1, episode]\n  - - gamma\n    - 0.99\n"
    )
    assert read_zoo_yaml(path) == {"train_freq": (1, "episode"), "gamma": 0.99}
    for text in ("!!python/name:os.system ''\n", "!!python/object/new:builtins.list []\n", "- 1\n"):
        path.write_text(text)
        with pytest.raises(ValueError, match=f"{path}"):
            read_zoo_yaml(path)
    for value, normalizes in (
        (None, False), (True, True), ({"norm_obs": False}, False),
        ("dict(norm_obs=True, norm_reward=False)", True), ("{'norm_obs': False}", False),
        ("dict(norm_reward=True)", True),
    ):  # fmt: skip
        assert _normalizes_obs(value, path) is normalizes
    with pytest.raises(ValueError, match="normalize .* is not a dict of literals"):
        _normalizes_obs("dict(norm_obs=__import__('os'))", path)

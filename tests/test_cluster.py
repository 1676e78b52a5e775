"""Campaigns on Ray (baselines.cluster): the same numbers as in one process, with 1 or 2
workers, and after a worker is killed mid-run."""

from __future__ import annotations

import functools
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from stable_baselines3.common.callbacks import BaseCallback

from baselines.families import classical_policy
from cmg_gym.cli import main
from cmg_gym.io import jsonable
from training.agents.loading import shipped_agents
from training.evaluation.benchmark import PolicySpec, benchmark
from training.learning.cluster import seed_run_dirs, train_seeds
from training.learning.train import latest_checkpoint

TWO = ("sensing", "yaw_offset")
# 8 episodes in chunks of 3, 3 and 2: an agent's numbers depend on the chunking, so this
# checks that every runner evaluates the same chunks.
GRID = {"quick": True, "episodes": 8, "chunk_episodes": 3, "out": None, "progress": False}
AGENT = next(p for p in shipped_agents() if p.name == "ppo_v1_s0")
BIN = Path(sys.executable).parent


def _numbers(report: dict) -> list[dict]:
    """The results without their wall times, as they are written to JSON."""
    return [{k: v for k, v in r.items() if k != "wall_time_s"} for r in jsonable(report["results"])]


@pytest.fixture(scope="module")
def local() -> dict:
    """The quick grid (3 classical policies and an agent) in this process."""
    return benchmark(TWO, [str(AGENT)], command="t", **GRID)


def test_two_workers_give_the_numbers_of_one_process(ray_local, local):
    remote = benchmark(TWO, [str(AGENT)], command="t", ray=True, **GRID)
    assert remote["ray"] == {"address": "local", "cpus": 2}
    assert _numbers(remote) == _numbers(local)
    assert {r["policy"] for r in local["results"]} == {"reference", "gsr", "gsr_tuned", "ppo_v1_s0"}
    assert all(r["status"] == "ok" for r in local["results"])


def _gsr(family, level, config):
    return classical_policy("gsr", family, level, "CMGSlew-v1")


def _killed_once(marks: str, family, level, config):
    """gsr, but the first chunk to build it kills its own worker (SIGKILL, as the OOM
    killer or a lost node would), once; every build leaves its worker's pid."""
    (Path(marks) / f"pid_{os.getpid()}").touch()
    try:
        fd = os.open(Path(marks) / "killed", os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    except FileExistsError:
        return _gsr(family, level, config)
    os.close(fd)
    os.kill(os.getpid(), signal.SIGKILL)
    raise AssertionError("unreachable")


def _raises_at_90(family, level, config):
    if level == 90.0:
        raise ValueError("no policy for a 90 deg offset")
    return _gsr(family, level, config)


def test_a_killed_worker_is_replaced_and_the_campaign_completes(ray_local, tmp_path):
    grid = dict(classical=(), agents=False, command="t", **GRID)
    custom = functools.partial(PolicySpec, kind="custom", env_id="CMGSlew-v1")
    plain = [custom("doomed", build=_gsr), custom("raiser", build=_raises_at_90)]
    dying = [
        custom("doomed", build=functools.partial(_killed_once, str(tmp_path))),
        custom("raiser", build=_raises_at_90),
    ]
    expected = benchmark(TWO, plain, **grid)
    remote = benchmark(TWO, dying, ray=True, **grid)
    assert (tmp_path / "killed").exists()  # a worker died mid-run, its task ran again
    assert len(list(tmp_path.glob("pid_*"))) >= 2
    assert _numbers(remote) == _numbers(expected)
    # A policy that raises is a result, on Ray as in one process.
    failed = [r for r in remote["results"] if r["status"] != "ok"]
    assert [(r["policy"], r["level"]) for r in failed] == [("raiser", 90.0)]
    assert failed[0]["error"] == "ValueError: no policy for a 90 deg offset"


@pytest.fixture
def one_cpu_cluster(tmp_path):
    """A Ray cluster of one CPU (one worker) started as `ray start --head` would be on a
    head node; killed by its process group at the end (its graceful stop takes ~30 s)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    log = tmp_path / "head.log"
    with log.open("w") as out:
        head = subprocess.Popen(
            [str(BIN / "ray"), "start", "--head", "--block", f"--port={port}", "--num-cpus=1",
             "--include-dashboard=false", "--disable-usage-stats"],
            start_new_session=True, stdout=out, stderr=subprocess.STDOUT,
        )  # fmt: skip
    deadline = time.monotonic() + 120
    while "Ray runtime started" not in log.read_text() and head.poll() is None:
        assert time.monotonic() < deadline, log.read_text()
        time.sleep(0.5)
    assert head.poll() is None, log.read_text()
    try:
        yield f"127.0.0.1:{port}"
    finally:
        os.killpg(head.pid, signal.SIGKILL)
        head.wait(timeout=60)


def test_one_worker_cluster_at_an_address_gives_the_same_numbers(one_cpu_cluster, local, tmp_path):
    path = tmp_path / "b.json"
    argv = [str(BIN / "cmg-gym"), "benchmark", "--family", "sensing", "--family", "yaw_offset",
            "--quick", "--episodes", "8", "--chunk-episodes", "3", "--policy", str(AGENT),
            "--out", str(tmp_path), "--json", str(path), "--no-progress", "--ray", one_cpu_cluster]  # fmt: skip
    done = subprocess.run(argv, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    report = json.loads(path.read_text())
    assert report["ray"] == {"address": one_cpu_cluster, "cpus": 1}
    assert _numbers(report) == _numbers(local)


def test_evaluate_on_ray_gives_the_numbers_of_one_process(ray_local, tmp_path):
    argv = ["evaluate", "--policy", str(AGENT), "--scenario", "paper_yaw_offset", "--episodes",
            "7", "--chunk-episodes", "3", "--no-progress", "--json"]  # fmt: skip
    assert main([*argv, str(tmp_path / "local.json")]) == 0
    assert main([*argv, str(tmp_path / "ray.json"), "--ray"]) == 0
    here, there = (json.loads((tmp_path / f"{n}.json").read_text()) for n in ("local", "ray"))
    assert len(here["episodes"]) == 7 and [e["seed"] for e in here["episodes"]] == list(range(7))
    assert there == here


TINY_PPO = {
    "n_timesteps": 1024,
    "policy": "MlpPolicy",
    "n_envs": 2,
    "n_steps": 64,
    "batch_size": 64,
    "n_epochs": 1,
    "policy_kwargs": "dict(net_arch=dict(pi=[8], vf=[8]))",
    "env_kwargs": {"scenario": "paper_yaw_offset", "horizon": 10.0},
}


class KillOnceAfterCheckpoint(BaseCallback):
    """Kills its own worker (SIGKILL) once, the first time the run has a checkpoint."""

    def __init__(self, marker: str, run_dir: str) -> None:
        super().__init__()
        self.marker, self.run_dir = Path(marker), Path(run_dir)

    def _on_step(self) -> bool:
        if latest_checkpoint(self.run_dir) is not None and not self.marker.exists():
            self.marker.touch()
            os.kill(os.getpid(), signal.SIGKILL)
        return True


def test_training_seeds_on_ray_one_run_each_and_a_killed_run_resumes(ray_local, tmp_path):
    config = tmp_path / "tiny.yml"
    config.write_text(yaml.safe_dump({"CMGSlew-v0": TINY_PPO}))
    argv = ["train", "--algo", "ppo", "--config", str(config), "--eval-episodes", "2",
            "--checkpoint-every", "256", "--no-progress"]  # fmt: skip
    assert main([*argv, "--seeds", "0,1", "--ray", "--out", str(tmp_path / "ray")]) == 0
    assert main([*argv, "--seed", "1", "--out", str(tmp_path / "one")]) == 0
    for seed in (0, 1):
        run = json.loads((tmp_path / "ray" / f"seed_{seed}" / "run.json").read_text())
        assert run["seed"] == seed and len(run["commands"]) == 1
        assert f"--seed {seed} --out {tmp_path / 'ray' / f'seed_{seed}'}" in run["commands"][0]
    # A run on a Ray worker is the run of `cmg-gym train --seed 1` in this process.
    ray_s1, one = (
        json.loads((tmp_path / d / "summary.json").read_text()) for d in ("ray/seed_1", "one")
    )
    assert ray_s1["final_eval_mean_return"] == one["final_eval_mean_return"]
    # A worker killed mid-run: Ray runs the task again, which resumes from the checkpoint.
    dirs = seed_run_dirs("ppo", [3], tmp_path / "killed", None)
    kill = KillOnceAfterCheckpoint(str(tmp_path / "killed.mark"), str(dirs[3]))
    (summary,) = train_seeds(
        "ppo", dirs, ray=True, config=str(config), eval_episodes=2, checkpoint_every=256,
        callbacks=[kill],
    )  # fmt: skip
    assert (tmp_path / "killed.mark").exists()
    assert summary["timesteps"] >= TINY_PPO["n_timesteps"]
    assert len(json.loads((dirs[3] / "run.json").read_text())["commands"]) == 2  # resumed once
    with pytest.raises(ValueError, match="already holds a run; use --resume"):
        train_seeds("ppo", dirs, ray=True, config=str(config))


def test_an_unreachable_address_is_a_one_line_error(capsys):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # closed again: nothing listens there
    argv = ["evaluate", "--policy", "gsr", "--episodes", "2", "--chunk-episodes", "1"]
    assert main([*argv, "--ray", f"127.0.0.1:{port}"]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line.startswith(f"cmg-gym: --ray 127.0.0.1:{port}: no Ray head reachable there")

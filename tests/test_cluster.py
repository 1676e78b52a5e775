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

from baselines.families import classical_policy
from cmg_gym.cli import main
from cmg_gym.io import jsonable
from training.agents import shipped_agents
from training.benchmark import PolicySpec, benchmark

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

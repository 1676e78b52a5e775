"""Campaigns in episode chunks (baselines.campaign), in one process: the chunking,
what it promises (the same chunks, the same bits, in any order) and what not, resuming a
benchmark, and the commands without Ray installed."""

from __future__ import annotations

import functools
import json
import subprocess
import sys

import pytest
import torch
from threadpoolctl import threadpool_info

from baselines.campaign import chunks, evaluate_campaign
from baselines.cluster import LocalRunner
from baselines.evaluation import evaluate, yaw_offset_options
from baselines.families import FAMILIES
from baselines.policies import make_policy
from cmg_gym.cli import main
from cmg_gym.config import SlewConfigV1, make_config
from training.agents.loading import load_policy, shipped_agents
from training.evaluation.benchmark import PolicySpec, benchmark, run_level

AGENT = next(p for p in shipped_agents() if p.name == "ppo_v1_s0")
CONFIG = make_config(SlewConfigV1, {"scenario": "paper"})


@pytest.fixture(autouse=True)
def one_torch_thread():
    # As cmg-gym benchmark does: two torch threads on 7 observations only fight for the cores.
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def test_chunks_cover_the_episodes_in_order():
    assert chunks(8, 3) == [(0, 3), (3, 6), (6, 8)]
    assert chunks(8, 8) == chunks(8, 100) == [(0, 8)]
    assert chunks(1, 1) == [(0, 1)]
    with pytest.raises(ValueError, match="chunk_episodes: must be an integer >= 1, got 0"):
        chunks(8, 0)


def _run(make, episodes, chunk, options=None, runner=None):
    return evaluate_campaign(
        make, "paper", episodes, 5, chunk_episodes=chunk, env_id="CMGSlew-v1",
        options=options, policy_name="p", runner=runner,
    )  # fmt: skip


class _LastFirst(LocalRunner):
    """This process, the chunks run last first (as a cluster's workers may finish them)."""

    def imap(self, fn, tasks, *, desc="tasks"):
        for i in reversed(range(len(tasks))):
            yield i, fn(*tasks[i])


def test_one_chunk_is_a_plain_evaluate_and_chunks_are_evaluates_of_their_slices():
    options = yaw_offset_options([0.1, -0.2, 0.3, -0.4, 0.5, -0.6, 0.7])
    agent = functools.partial(load_policy, AGENT, CONFIG)
    plain = evaluate(
        agent(), "paper", 7, 5, options=options, progress=False, policy_name="p",
        env_id="CMGSlew-v1",
    )  # fmt: skip
    assert _run(agent, 7, 7, options).to_dict() == plain.to_dict()
    # Each chunk is the evaluate of its episodes: seeds 5 + i, its slice of the options.
    chunked = _run(agent, 7, 3, options)
    parts = [
        evaluate(agent(), "paper", b - a, 5 + a, options=options[a:b], progress=False,
                 env_id="CMGSlew-v1").episodes
        for a, b in chunks(7, 3)
    ]  # fmt: skip
    assert chunked.episodes == [e for p in parts for e in p]
    assert [e["seed"] for e in chunked.episodes] == list(range(5, 12))
    # A network's actions can depend on the batch in their last bits (torch picks its
    # kernels by batch size; whether they do depends on the CPU and BLAS, so it is not
    # asserted), so the chunk size is part of what defines an agent's numbers: the same
    # chunks give the same bits, in whatever order they run and finish ...
    assert _run(agent, 7, 3, options, _LastFirst()).to_dict() == chunked.to_dict()
    # ... while a classical policy acts on each episode alone: any chunking, same bits.
    # (every chunk size: numpy's SIMD arctan2 once gave the reported yaw offsets other
    # last bits at chunk size 3 than at 7.)
    gsr = functools.partial(make_policy, "gsr", CONFIG)
    whole = _run(gsr, 7, 7, options).to_dict()
    for chunk in range(1, 7):
        assert _run(gsr, 7, chunk, options).to_dict() == whole, f"chunks of {chunk}"


def _gsr(family, level, config):
    return make_policy("gsr", config)


def _interrupted_at(calls: list, at: int, family, level, config):
    calls.append(level)
    if len(calls) == at:
        raise KeyboardInterrupt  # as Ctrl-C (or a dead driver) stops a campaign
    return _gsr(family, level, config)


def test_an_interrupted_benchmark_resumes_from_its_chunks(tmp_path):
    grid = dict(classical=(), agents=False, quick=True, episodes=5, chunk_episodes=2,
                progress=False, command="t")  # fmt: skip
    spec = functools.partial(PolicySpec, "g", "custom", "CMGSlew-v1")
    full = benchmark(["sensing"], [spec(_gsr)], out=tmp_path / "full", **grid)
    assert not (tmp_path / "full" / "chunks").exists()  # complete: nothing kept to resume
    out, calls = tmp_path / "cut", []
    with pytest.raises(KeyboardInterrupt):
        benchmark(["sensing"], [spec(functools.partial(_interrupted_at, calls, 4))], out=out,
                  **grid)  # fmt: skip
    store = out / "chunks" / "g"
    assert sorted(f.name for f in store.glob("*.json")) == [
        "sensing_0_0-2.json", "sensing_0_2-4.json", "sensing_0_4-5.json"
    ]  # fmt: skip
    # One finished chunk marked, to see that the resumed run reads it instead of rerunning.
    marked = store / "sensing_0_0-2.json"
    kept = json.loads(marked.read_text())
    kept["episodes"][0]["final_error_deg"] = 123.0
    marked.write_text(json.dumps(kept))
    with pytest.raises(ValueError, match="--resume: .* other settings \\(episodes\\)"):
        benchmark(["sensing"], [spec(_gsr)], out=out, resume=True, **{**grid, "episodes": 6})
    calls.clear()
    resumed = benchmark(
        ["sensing"], [spec(functools.partial(_interrupted_at, calls, 0))], out=out,
        resume=True, **grid,
    )  # fmt: skip
    assert calls == [0.75] * 3  # only the level whose chunks were missing
    assert resumed["results"][0]["aggregate"]["final_error_deg_max"] == 123.0
    assert resumed["results"][1] == {
        **full["results"][1],
        "wall_time_s": resumed["results"][1]["wall_time_s"],
    }
    keys = ("success_rate", "min_singularity_measure_min", "episode_success")
    assert [r[k] for r in resumed["results"] for k in keys] == [
        r[k] for r in full["results"] for k in keys
    ]
    assert not (out / "chunks").exists()


def test_without_ray_the_commands_run_and_ray_asks_for_the_extra(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # as if Ray were not installed
    argv = ["evaluate", "--policy", "gsr", "--episodes", "2", "--no-progress"]
    assert main(argv) == 0
    assert main([*argv, "--ray"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["cmg-gym: --ray: Ray is not installed; pip install 'cmg-gym[cluster]'"]
    with pytest.raises(ValueError, match=r"cmg-gym\[cluster\]"):
        benchmark(["sensing"], classical=("gsr",), agents=False, quick=True, episodes=1,
                  out=None, progress=False, ray=True)  # fmt: skip


def test_baselines_import_neither_ray_nor_training():
    code = (
        "import sys, baselines.cli_evaluate, baselines.campaign, baselines.cluster; "
        "print(sorted(m for m in ('ray', 'training', 'torch') if m in sys.modules))"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.strip() == "[]"


def test_every_chunk_runs_on_one_blas_thread():
    # SLSQP (the re-planning reference) ends in other last bits on 2 BLAS threads than on
    # 1, and a Ray worker has 1: so every chunk, wherever it runs, has 1.
    seen = []

    def build(family, level, config):
        seen.append({i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"})
        return make_policy("gsr", config)

    spec = PolicySpec("probe", "custom", "CMGSlew-v1", build)
    entry = run_level(spec, FAMILIES["yaw_offset"], 0.0, 3, 0, chunk_episodes=2)
    assert entry["status"] == "ok" and seen == [{1}, {1}]

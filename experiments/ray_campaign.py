"""Throughput of a benchmark campaign on a local Ray instance against one process.

Runs the same ``cmg-gym benchmark`` grid twice in one run, first in this process, then
as Ray tasks on a local instance of ``--cpus`` CPUs, checks that every number is the
same, and prints the episodes per second of each and their ratio (the target: >= 1.7x on
2 CPUs at 200 episodes per level of the default grid)::

    .venv/bin/python experiments/ray_campaign.py --episodes 200            # the target's grid
    .venv/bin/python experiments/ray_campaign.py --episodes 40 --no-agents --json out.json

The Ray side's time is the campaign's alone; the instance's start-up (a few seconds, once
per command) is printed beside it. Nothing is written but ``--json``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from cmg_gym.io import jsonable, write_json  # noqa: E402


def _numbers(report: dict) -> list[dict]:
    return [{k: v for k, v in r.items() if k != "wall_time_s"} for r in jsonable(report["results"])]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--episodes", type=int, default=200, help="episodes per level (default 200)")
    p.add_argument("--family", action="append", default=None, help="default: all")
    p.add_argument("--agents", action=argparse.BooleanOptionalAction, default=True)
    p.add_argument("--cpus", type=int, default=2, help="CPUs of the local Ray instance")
    p.add_argument("--chunk-episodes", type=int, default=None, help="default the benchmark's")
    p.add_argument("--json", default=None, metavar="PATH")
    args = p.parse_args(argv)

    import ray

    from baselines.campaign import DEFAULT_CHUNK_EPISODES
    from training.evaluation.benchmark import benchmark

    grid = {
        "families": args.family, "agents": args.agents, "episodes": args.episodes,
        "chunk_episodes": args.chunk_episodes or DEFAULT_CHUNK_EPISODES, "out": None,
        "progress": False, "command": " ".join(["experiments/ray_campaign.py", *sys.argv[1:]]),
    }  # fmt: skip
    load = os.getloadavg()[0]
    began = time.monotonic()
    local = benchmark(**grid)
    local_s = time.monotonic() - began
    began = time.monotonic()
    ray.init(address="local", num_cpus=args.cpus, include_dashboard=False, logging_level="WARNING")
    startup_s = time.monotonic() - began
    try:
        began = time.monotonic()
        remote = benchmark(**grid, ray=True)
        ray_s = time.monotonic() - began
    finally:
        ray.shutdown()
    episodes = sum(r["episodes"] for r in local["results"])
    same = _numbers(local) == _numbers(remote)
    figures = {
        "episodes": episodes,
        "jobs": len(local["results"]),
        "chunk_episodes": grid["chunk_episodes"],
        "local_wall_time_s": local_s,
        "ray_wall_time_s": ray_s,
        "ray_startup_s": startup_s,
        "ray_cpus": args.cpus,
        "local_episodes_per_s": episodes / local_s,
        "ray_episodes_per_s": episodes / ray_s,
        "speedup": local_s / ray_s,
        "numbers_identical": same,
        "load_average_start": load,
        "load_average_end": os.getloadavg()[0],
        "command": grid["command"],
    }
    print(
        f"{episodes} episodes ({figures['jobs']} jobs, chunks of {grid['chunk_episodes']}): "
        f"one process {local_s:.0f} s = {figures['local_episodes_per_s']:.1f} episodes/s; "
        f"Ray, {args.cpus} CPUs, {ray_s:.0f} s = {figures['ray_episodes_per_s']:.1f} episodes/s "
        f"(+{startup_s:.0f} s start-up): {figures['speedup']:.2f}x; numbers identical: "
        f"{'yes' if same else 'NO'} (1-min load average {load:.1f} at the start)"
    )
    if args.json:
        write_json(args.json, figures)
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())

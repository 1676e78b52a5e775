"""The reward ablation of CMGSlew-v1 (docs/agents.md): evaluate the ablation runs and
print their table.

The runs (10M steps each, the learning rate decaying over them, seed 10; the full
reward and one run per removed term, two at a time on 2 cores, ~13 min each)::

    cmg-gym train --algo ppo --config training/configs/ppo_v1.yml --seed 10 \
        --timesteps 10000000 --max-minutes 16 --out runs/abl_full --no-progress
    cmg-gym train --algo ppo --config training/configs/ablation/ppo_v1_<term>.yml \
        --seed 10 --timesteps 10000000 --max-minutes 16 --out runs/abl_<term> --no-progress

then ``python experiments/ablation.py runs/abl_*``: each run is evaluated with
``cmg-gym evaluate`` on the held-out seeds 424242.. (50 episodes) on the ``+-40 deg``
yaw offsets and on random slews; the JSON goes to ``<run>/ablation_<scenario>.json``
(kept: a second call only prints the table).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

SCENARIOS = ("paper_yaw_offset", "random")
SEED = 424242
EPISODES = 50


def evaluate(run: Path, scenario: str) -> dict:
    out = run / f"ablation_{scenario}.json"
    if not out.exists():
        cmd = [
            str(Path(sys.executable).with_name("cmg-gym")), "evaluate", "--policy", str(run),
            "--scenario", scenario, "--episodes", str(EPISODES), "--seed", str(SEED),
            "--json", str(out), "--no-progress",
        ]  # fmt: skip
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    return json.loads(out.read_text())["aggregate"]


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("runs", nargs="+", type=Path, help="run directories (runs/abl_*)")
    args = p.parse_args(argv)
    print(
        "| run | yaw: success | err p95 deg | min m (min) | drift median deg | effort "
        "| random: success | min m median |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for run in args.runs:
        if not (run / "agent.json").exists():
            print(f"| {run.name} | (no agent: run unfinished) |||||||")
            continue
        y, r = (evaluate(run, s) for s in SCENARIOS)
        print(
            f"| {run.name.removeprefix('abl_')} | {y['success_rate']:.0%} "
            f"| {y['final_error_deg_p95']:.3g} | {y['min_singularity_measure_min']:.2g} "
            f"| {y['final_gimbal_drift_deg_median']:.3g} "
            f"| {y['gimbal_effort_rad2_per_s_mean']:.3g} | {r['success_rate']:.0%} "
            f"| {r['min_singularity_measure_median']:.2g} |"
        )


if __name__ == "__main__":
    main()

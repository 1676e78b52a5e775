"""Agents at chosen benchmark family levels, on your own seeds, without the classical policies.

``cmg-gym benchmark --policy DIR`` runs every classical policy beside an agent on the
benchmark's held-out seeds; this is the quick loop for tuning a student on other seeds:
each agent runs the benchmark's job (``training.evaluation.benchmark.run_level``) at each
``FAMILY:LEVEL``, episode ``i`` seeded ``--seed + i``, and one markdown row of success
rates per agent is printed::

    .venv/bin/python experiments/family_levels.py runs/fam3_s0 training/pretrained/ppo_families_student_s1 \\
        --seed 7000 --episodes 40 --json out.json
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from cmg_gym.io import write_json  # noqa: E402

DEFAULT_LEVELS = (
    "model_uncertainty:0.25", "model_uncertainty:0.5", "sensing:0.75", "disturbance:1",
    "disturbance:2", "disturbance:3", "actuator:2", "fault:30", "fault:75", "fault:120",
    "agile:100", "agile:75", "agile:60", "yaw_offset:60", "yaw_offset:120",
)  # fmt: skip


def _level(text: str) -> tuple[str, float]:
    from baselines.families import FAMILIES

    name, sep, value = text.partition(":")
    if not sep or name not in FAMILIES:
        raise argparse.ArgumentTypeError(
            f"expected FAMILY:LEVEL with FAMILY one of {sorted(FAMILIES)}, got {text!r}"
        )
    try:
        return name, float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"level of {text!r} is not a number") from None


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("agents", nargs="+", help="agent directories (safe format)")
    p.add_argument("--level", type=_level, action="append", default=None, metavar="FAMILY:LEVEL",
                   help="repeatable; default: " + " ".join(DEFAULT_LEVELS))  # fmt: skip
    p.add_argument("--seed", type=int, default=7000)
    p.add_argument("--episodes", type=int, default=40)
    p.add_argument("--json", default=None, metavar="PATH")
    args = p.parse_args(argv)
    levels = args.level or [_level(x) for x in DEFAULT_LEVELS]

    from baselines.families import FAMILIES
    from training.evaluation.benchmark import agent_spec, run_level

    results: dict[str, dict[str, dict]] = {}
    for agent in args.agents:
        # the benchmark's own job: the agent in its env id, at each level with the family's
        # env kwargs whatever task features it was trained over (agent_spec)
        spec = agent_spec(agent)
        row = results.setdefault(agent, {})
        for fam, level in levels:
            entry = run_level(spec, FAMILIES[fam], level, args.episodes, args.seed)
            if entry["status"] != "ok":
                raise SystemExit(f"{agent} at {fam} {level:g}: {entry['error']}")
            row[f"{fam}:{level:g}"] = entry["aggregate"]
    print(f"success (%), {args.episodes} episodes per level seeded {args.seed} + i")
    print("| agent | " + " | ".join(f"{f} {lv:g}" for f, lv in levels) + " |")
    print("|---|" + "---|" * len(levels))
    for agent, row in results.items():
        cells = " | ".join(f"{100 * g['success_rate']:.0f}" for g in row.values())
        print(f"| {agent} | {cells} |")
    if args.json:
        write_json(args.json, {"seed": args.seed, "episodes": args.episodes, "results": results})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

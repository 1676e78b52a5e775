"""Residual PPO on ``gsr_tuned`` at one benchmark family level: train, then score the agent
beside its base on that level's benchmark job.

``gsr_tuned`` takes its gains from a family level, which a residual config's ``base`` (a
policy name) cannot carry; this probe registers ``gsr_tuned_<family>`` (``gsr_tuned``
built for the chosen family and level, :func:`baselines.registry.register_policy`) and
trains ``training/configs/ppo_residual_gsr_tuned_disturbance.yml``, whose base is that
name, with the level's env kwargs. The agent it writes loads only where the name is
registered (this script). Scored like a benchmark cell (``run_level``), episode ``i``
seeded ``--eval-seed + i``::

    .venv/bin/python experiments/residual_gsr_tuned.py --seed 1 --out runs/res_gsr_s1 \\
        --family disturbance --level 5 --eval-seed 7000 --episodes 40
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

CONFIG = ROOT / "training/configs/ppo_residual_gsr_tuned_disturbance.yml"


def register(family: str, level: float) -> str:
    """Register ``gsr_tuned_<family>``: ``gsr_tuned`` with that family level's gains."""
    from baselines.registry import POLICIES, PolicyEntry, build_policy, register_policy

    name = f"gsr_tuned_{family}"
    if name not in POLICIES:
        register_policy(PolicyEntry(
            name, f"gsr_tuned with the gains of {family} {level:g}",
            lambda config, fam, lv, **kw: build_policy("gsr_tuned", config, family, level, **kw),
            benchmark=False, compare=False,
        ))  # fmt: skip
    return name


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--family", default="disturbance")
    p.add_argument("--level", type=float, default=5.0)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--config", type=Path, default=CONFIG)
    p.add_argument("--max-minutes", type=float, default=30.0)
    p.add_argument("--eval-seed", type=int, default=7000)
    p.add_argument("--episodes", type=int, default=40)
    p.add_argument("--skip-training", action="store_true", help="score an existing --out")
    args = p.parse_args(argv)

    from baselines.families import FAMILIES
    from cmg_gym.cli import main as cli
    from training.evaluation.benchmark import agent_spec, classical_spec, run_level

    if args.family not in FAMILIES:
        raise SystemExit(f"--family: unknown {args.family!r}; known: {', '.join(FAMILIES)}")
    base = register(args.family, args.level)
    if not args.skip_training:
        rc = cli(["train", "--algo", "ppo", "--config", str(args.config), "--seed",
                  str(args.seed), "--out", str(args.out), "--max-minutes",
                  str(args.max_minutes), "--no-progress"])  # fmt: skip
        if rc:
            return rc
    fam = FAMILIES[args.family]
    for spec in (classical_spec("gsr_tuned"), agent_spec(args.out)):
        entry = run_level(spec, fam, args.level, args.episodes, args.eval_seed)
        if entry["status"] != "ok":
            raise SystemExit(f"{spec.name} at {args.family} {args.level:g}: {entry['error']}")
        g = entry["aggregate"]
        print(f"{spec.name} at {args.family} {args.level:g}: success {g['success_rate']:.0%}, "
              f"median final error {g['final_error_deg_median']:.3g} deg, worst min m "
              f"{g['min_singularity_measure_min']:.2g}  (residual base: {base})", flush=True)  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

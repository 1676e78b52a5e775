"""``cmg-gym demos``: an expert's rollouts as a dataset of labelled transitions (.npz).

The same rollouts ``cmg-gym train`` clones from (:func:`training.learning.imitation.rollout`),
written on their own: ``Demonstrations.load(path)`` reads them back (format in
docs/agents.md, "Learning from the expert"). Episode i is reset with seed ``S + i``,
so the same command writes the same file.
"""

from __future__ import annotations

import argparse
import math
from typing import Any

from cmg_gym.io import write_json


def register(subparsers: Any) -> None:
    """Add ``cmg-gym demos``."""
    p = subparsers.add_parser(
        "demos",
        help="record an expert's rollouts as a dataset of labelled transitions (.npz)",
        description=(
            "Run an expert (the reference, a classical policy, or 'privileged': the regulator "
            "with each episode's truth) for --episodes episodes seeded S, S+1, ... and write "
            "every visited state with the expert's action to --out (npz: observations, "
            "actions, episodes, steps, rounds, metadata as JSON). Optional action noise "
            "(--noise-std) shows the expert's corrections; --memory records the student's "
            "input with that memory."
        ),
    )
    p.add_argument("--expert", default="reference", help="expert name (default reference)")
    p.add_argument("--env-id", default="CMGSlew-v1")
    p.add_argument("--scenario", default="random")
    p.add_argument("--episodes", type=int, default=64)
    p.add_argument("--seed", type=int, default=1_000_000)
    p.add_argument("--noise-std", type=float, default=0.0, help="action noise (action units)")
    p.add_argument("--memory", default=None, help="first_observation or history (default none)")
    p.add_argument("--keep-failed", action="store_true", help="keep the expert's failed episodes")
    p.add_argument("--env-kwarg", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--out", required=True, help="the .npz file to write")
    p.add_argument("--json", default=None, metavar="PATH", help="also write the numbers here")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from baselines.cli_evaluate import parse_env_kwargs
    from training.agents.loading import acting_env
    from training.agents.memory import check_memory
    from training.learning.imitation import (
        ImitationConfig,
        clean_expert_rollouts,
        expert_labeller,
        rollout,
    )

    if args.episodes < 1:
        raise ValueError(f"--episodes: must be >= 1, got {args.episodes}")
    if not (math.isfinite(args.noise_std) and args.noise_std >= 0):
        raise ValueError(f"--noise-std: must be >= 0, got {args.noise_std}")
    memory = check_memory(args.memory, "--memory")
    ImitationConfig(expert=args.expert)  # the expert's name, checked before anything runs
    kwargs = {**parse_env_kwargs(args.env_kwarg), "scenario": args.scenario}
    env = acting_env(args.env_id, kwargs)
    label = expert_labeller(args.expert, env.config)
    demos, stats = rollout(
        args.env_id, kwargs, label, args.episodes, args.seed, memory=memory,
        noise_std=args.noise_std, progress=not args.no_progress,
    )  # fmt: skip
    if not args.keep_failed:
        demos = clean_expert_rollouts(demos, stats)
    demos.metadata.update(expert=args.expert, memory=memory, noise_std=args.noise_std)
    demos.save(args.out)
    summary = {
        "out": args.out,
        "expert": args.expert,
        "env_id": args.env_id,
        "env_kwargs": kwargs,
        "samples": len(demos),
        **{k: v for k, v in stats.to_dict().items()},
    }
    print(
        f"{args.expert} on {args.env_id} {args.scenario}: {stats.episodes} episodes in "
        f"{stats.wall_time_s:.1f} s, success {100 * stats.success_rate:.0f}%, final error "
        f"p95 {stats.final_error_deg_p95:.3g} deg; {len(demos)} transitions -> {args.out}"
        + (f" ({len(stats.failed_seeds)} failed episodes left out)" if stats.failed_seeds
           and not args.keep_failed else "")  # fmt: skip
    )
    if args.json:
        write_json(args.json, summary)
    return 0

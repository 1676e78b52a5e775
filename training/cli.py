"""``cmg-gym train`` and ``cmg-gym compare`` (plugins of the ``cmg_gym.commands`` group)."""

from __future__ import annotations

import argparse
import shlex
import sys
from typing import Any

from baselines.cluster import add_ray_argument
from cmg_gym.io import write_json

ALGO_NAMES = ("ppo", "sac", "td3")


def register_train(subparsers: Any) -> None:
    """Add ``cmg-gym train``."""
    p = subparsers.add_parser(
        "train",
        help="train an SB3 agent (PPO, SAC, TD3) on a cmg-gym env (default CMGSlew-v0)",
        description=(
            "Train a Stable-Baselines3 agent from an RL Zoo style config (default "
            "training/configs/<algo>.yml; its one top-level key is the env id). Writes a run "
            "directory with the config, the agent in the safe format (agent.json, "
            "policy.safetensors, normalization.json) and in SB3's (model.zip, "
            "vecnormalize.pkl), checkpoints, TensorBoard logs and summary.json. --resume "
            "loads the run's checkpoints, SB3 pickles it trusts as your own files."
        ),
    )
    p.add_argument("--algo", choices=ALGO_NAMES, required=True)
    p.add_argument(
        "--config", default=None, help="RL Zoo YAML file (one top-level key: the env id)"
    )
    p.add_argument("--timesteps", type=int, default=None, help="override n_timesteps")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--seeds",
        default=None,
        metavar="S0,S1,...",
        help="one run per seed (instead of --seed), each in <out>/seed_<s> (default "
        "runs/<algo>-s<seed>-<time>); one after the other, or as Ray tasks with --ray",
    )
    p.add_argument("--n-envs", type=int, default=None, help="override n_envs")
    p.add_argument("--out", default=None, help="run directory (default runs/<algo>-s<seed>-<time>)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out")
    p.add_argument(
        "--residual",
        default=None,
        metavar="BASE",
        help="learn a correction on a classical policy (e.g. reference)",
    )
    p.add_argument(
        "--init-from",
        default=None,
        metavar="AGENT_DIR",
        help="start from a trained agent's weights and observation normalization (its safe "
        "format: agent.json, policy.safetensors), e.g. to fine-tune it on harder tasks; "
        "same algo, network and spaces; not with --resume",
    )
    p.add_argument("--vec-env", choices=("native", "subproc", "dummy"), default="native")
    p.add_argument("--eval-episodes", type=int, default=16)
    p.add_argument("--eval-every", type=int, default=None, help="env steps between evaluations")
    p.add_argument("--checkpoint-every", type=int, default=None, help="env steps between saves")
    p.add_argument("--max-minutes", type=float, default=None, help="stop after this wall time")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--json", default=None, metavar="PATH", help="also write the summary here")
    add_ray_argument(p, "train each seed of --seeds")
    p.set_defaults(func=_run_train)


def _run_train(args: argparse.Namespace) -> int:
    if args.eval_episodes < 1:
        raise ValueError(f"--eval-episodes: must be >= 1, got {args.eval_episodes}")
    kwargs = {
        "config": args.config,
        "timesteps": args.timesteps,
        "n_envs": args.n_envs,
        "resume": args.resume,
        "residual": args.residual,
        "init_from": args.init_from,
        "vec_env": args.vec_env,
        "eval_episodes": args.eval_episodes,
        "eval_every": args.eval_every,
        "checkpoint_every": args.checkpoint_every,
        "max_minutes": args.max_minutes,
        "progress": not args.no_progress,
    }
    if args.seeds is None and args.ray is None:
        from training.learning.train import train

        summary = train(
            args.algo,
            seed=args.seed,
            out=args.out,
            command=shlex.join(["cmg-gym", *sys.argv[1:]]),
            **kwargs,
        )
        print(_train_line(summary))
        if args.json:
            write_json(args.json, summary)
        return 0
    from training.learning.cluster import parse_seeds, seed_run_dirs, train_seeds

    seeds = parse_seeds(args.seeds) if args.seeds is not None else [args.seed]
    dirs = seed_run_dirs(args.algo, seeds, args.out, args.residual)
    summaries = train_seeds(
        args.algo,
        dirs,
        ray=args.ray,
        commands={s: _seed_command(args, s, dirs[s]) for s in seeds},
        **kwargs,
    )
    for seed, summary in zip(seeds, summaries, strict=True):
        print(f"seed {seed} ({dirs[seed]}): {_train_line(summary)}")
    if args.json:
        write_json(args.json, {"runs": summaries})
    return 0


def _seed_command(args: argparse.Namespace, seed: int, run_dir: Any) -> str:
    """The single-run command of one seed of ``--seeds``, as its run records it."""
    argv = ["cmg-gym", "train", "--algo", args.algo, "--seed", str(seed), "--out", str(run_dir)]
    for flag, value in (
        ("--config", args.config), ("--timesteps", args.timesteps), ("--n-envs", args.n_envs),
        ("--residual", args.residual), ("--init-from", args.init_from),
        ("--eval-every", args.eval_every), ("--checkpoint-every", args.checkpoint_every),
        ("--max-minutes", args.max_minutes),
    ):  # fmt: skip
        if value is not None:
            argv += [flag, str(value)]
    argv += ["--vec-env", args.vec_env, "--eval-episodes", str(args.eval_episodes)]
    return shlex.join(argv + (["--resume"] if args.resume else []))


def _train_line(summary: dict[str, Any]) -> str:
    name = summary["algo"].upper() + (
        f" + residual on {summary['residual']}" if summary["residual"] else ""
    )
    return (
        f"{name}: {summary['timesteps']} steps in {summary['wall_time_s']:.0f} s; "
        f"eval success {100 * summary['final_eval_success_rate']:.0f}% "
        f"(return {summary['final_eval_mean_return']:.1f}); paper slew: final error "
        f"{summary['paper_final_error_deg']:.3f} deg, rate {summary['paper_final_rate_deg_per_s']:.4f} "
        f"deg/s, min m {summary['paper_min_singularity_measure']:.3f}"
    )


def register_compare(subparsers: Any) -> None:
    """Add ``cmg-gym compare``."""
    p = subparsers.add_parser(
        "compare",
        help="compare the reference controller, steering laws and trained agents",
        description=(
            "Evaluate the paper's reference controller, the classical steering laws and the "
            "shipped trained agents on the paper, paper_yaw_offset and random scenarios; "
            "write REPORT.md and PNG figures to --out."
        ),
    )
    p.add_argument("--out", default="compare", help="output directory (default compare/)")
    p.add_argument("--episodes", type=int, default=50, help="episodes per random scenario")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--agent",
        action="append",
        default=None,
        metavar="PATH",
        help="agent or run directory to include (default: training/pretrained/*)",
    )
    p.add_argument(
        "--policy",
        action="append",
        default=None,
        metavar="NAME",
        help="a classical policy to add to the default ones (repeatable; any name "
        "cmg-gym evaluate --policy takes, e.g. gsr_tuned, here with the paper's gains)",
    )
    p.add_argument(
        "--trust",
        action="store_true",
        help="also load SB3 zips and pickles for --agent (they can run code: your own only)",
    )
    p.add_argument(
        "--allow-env-mismatch",
        action="store_true",
        help="compare agents trained with another dt, horizon, rate bound or plant too",
    )
    p.add_argument(
        "--figures-dir", default=None, help="where the PNGs go (default --out); linked relatively"
    )
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--json", default=None, metavar="PATH")
    p.set_defaults(func=_run_compare)


def _run_compare(args: argparse.Namespace) -> int:
    import torch

    from training.evaluation.compare import compare

    # one thread: with another job on the other core, torch's default two ran agents 30x slower
    torch.set_num_threads(1)

    if args.episodes < 1:
        raise ValueError(f"--episodes: must be >= 1, got {args.episodes}")
    from baselines.registry import policy_names

    classical = policy_names("compare")
    classical += tuple(n for n in dict.fromkeys(args.policy or ()) if n not in classical)
    result = compare(
        classical=classical,
        out=args.out,
        episodes=args.episodes,
        seed=args.seed,
        agents=args.agent,
        progress=not args.no_progress,
        figures_dir=args.figures_dir,
        trust=args.trust,
        allow_env_mismatch=args.allow_env_mismatch,
    )
    print(result["table_text"])
    print(f"report: {result['report']}")
    if args.json:
        write_json(args.json, {k: v for k, v in result.items() if k != "table_text"})
    return 0

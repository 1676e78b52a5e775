"""Learning curves of the action range: the agent's action map against env steps, at equal
budget, on one fixed evaluation set.

    python experiments/action_range.py train --algo ppo --variant linear_0.025 --seed 1 \\
        --timesteps 3000000 --out runs/range
    python experiments/action_range.py plot runs/range --figure docs/figures/action_range.png

``train`` runs ``training.learning.train.train`` with the algorithm's CMGSlew-v1 config
(``ppo_v1.yml``; SAC: ``sac.yml``'s settings on CMGSlew-v1 random slews) and the variant's
``action_map``, and every ``--points``-th of the budget exports the current model in the
safe format and evaluates it with the benchmark's loop (``baselines.evaluation.evaluate``)
on the same random slews (``--eval-episodes`` episodes from seed ``--eval-seed``,
deterministic): success, final error p95, median and worst min m, median gimbal drift and
mean effort go to ``curve.json`` in the run directory. ``plot`` draws every
``curve.json`` under a directory, one panel per figure, one colour per variant, one line
per seed, one row per algorithm, and prints the last point of each run.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from baselines.evaluation import evaluate
from training.agents.action_map import parse_action_map
from training.agents.format import model_exporter
from training.agents.loading import load_policy
from training.learning.train import read_env_config, train

CONFIGS = Path(__file__).resolve().parent.parent / "training" / "configs"
#: name -> action map (None: the hardware's box, today's range)
VARIANTS: dict[str, dict[str, Any] | None] = {
    "identity": None,
    "linear_0.1": {"kind": "linear", "scale": 0.1},  # +-0.2 rad/s
    "linear_0.025": {"kind": "linear", "scale": 0.025},  # +-0.05 rad/s
    "cubic_0.02": {"kind": "cubic", "scale": 0.02},  # slope 0.04 rad/s, edge 2 rad/s
}
METRICS = (
    ("success_rate", "success", False),
    ("final_error_deg_p95", "final error p95 [deg]", True),
    ("min_singularity_measure_median", "median min m", False),
    ("min_singularity_measure_min", "worst min m", True),
    ("final_gimbal_drift_deg_median", "median gimbal drift [deg]", True),
    ("gimbal_effort_rad2_per_s_mean", "effort [rad^2/s]", True),
)


def config_for(algo: str, variant: str, out: Path) -> Path:
    """The variant's config file: the algorithm's CMGSlew-v1 settings plus its map."""
    if algo == "ppo":
        env_id, hp = read_env_config(CONFIGS / "ppo_v1.yml")
    elif algo == "sac":
        _, hp = read_env_config(CONFIGS / "sac.yml")
        env_id, hp["env_kwargs"] = "CMGSlew-v1", {"scenario": "random"}
    else:
        raise ValueError(f"--algo: expected ppo or sac, got {algo!r}")
    amap = VARIANTS[variant]
    if amap is not None:
        hp["action_map"] = amap
    import yaml

    path = out / "variant.yml"
    out.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump({env_id: hp}, sort_keys=False))
    return path


class CurvePoints(BaseCallback):
    """Every ``every`` env steps (and at the end), evaluate the current model on the fixed
    set and append the row to ``path``."""

    def __init__(self, run_dir: Path, every: int, episodes: int, seed: int) -> None:
        super().__init__()
        self.run_dir, self.every, self.episodes, self.seed = run_dir, every, episodes, seed
        self.next_at, self.points, self.export = every, [], None

    def _on_training_start(self) -> None:
        run = json.loads((self.run_dir / "run.json").read_text())
        amap = run.get("action_map")
        self.env_id = run["env_id"]
        self.export = model_exporter(
            run["algo"], run["env_id"], run["env_kwargs"], None, None, None,
            None if amap is None else parse_action_map(amap, "run.json"),
        )  # fmt: skip
        self.point()

    def point(self) -> None:
        with tempfile.TemporaryDirectory() as tmp:
            self.export(self.model, tmp)
            policy = load_policy(tmp)
            result = evaluate(
                policy, "random", self.episodes, self.seed, progress=False, env_id=self.env_id
            )
        a = result.aggregate
        row = {"timesteps": int(self.model.num_timesteps), "time": time.time()}
        row.update({key: float(a[key]) for key, _, _ in METRICS})
        self.points.append(row)
        (self.run_dir / "curve.json").write_text(json.dumps(self.points, indent=1))
        print(
            f"{row['timesteps']:>9d} steps: success {row['success_rate']:.2f} "
            f"p95 {row['final_error_deg_p95']:.3g} deg, min m {row['min_singularity_measure_median']:.3f}"
            f"/{row['min_singularity_measure_min']:.3f}, effort {row['gimbal_effort_rad2_per_s_mean']:.3g}",
            flush=True,
        )

    def _on_step(self) -> bool:
        if self.model.num_timesteps >= self.next_at:
            self.next_at += self.every
            self.point()
        return True

    def _on_training_end(self) -> None:
        if self.points[-1]["timesteps"] != self.model.num_timesteps:
            self.point()


def cmd_train(args: argparse.Namespace) -> int:
    out = Path(args.out) / f"{args.algo}_{args.variant}_s{args.seed}"
    config = config_for(args.algo, args.variant, out)
    curve = CurvePoints(
        out / "run", args.timesteps // args.points, args.eval_episodes, args.eval_seed
    )
    train(
        args.algo,
        config=config,
        timesteps=args.timesteps,
        seed=args.seed,
        out=out / "run",
        max_minutes=args.max_minutes,
        progress=False,
        eval_every=args.timesteps,  # the run's own evaluation: once; the curve does the rest
        callbacks=[curve],
    )
    # the curve lives beside the run
    (out / "curve.json").write_text((out / "run" / "curve.json").read_text())
    return 0


def cmd_plot(args: argparse.Namespace) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs: dict[str, dict[str, list[list[dict[str, float]]]]] = {}
    for path in sorted(Path(args.root).glob("*/curve.json")):
        algo, rest = path.parent.name.split("_", 1)
        variant = rest.rsplit("_s", 1)[0]
        runs.setdefault(algo, {}).setdefault(variant, []).append(json.loads(path.read_text()))
    if not runs:
        raise SystemExit(f"plot: no */curve.json under {args.root}")
    algos = sorted(runs, key=lambda a: ("ppo", "sac").index(a) if a in ("ppo", "sac") else 9)
    colours = dict(zip(VARIANTS, ("tab:grey", "tab:blue", "tab:green", "tab:red"), strict=True))
    fig, axes = plt.subplots(
        len(algos), len(METRICS), figsize=(3.1 * len(METRICS), 2.7 * len(algos)), squeeze=False
    )
    for i, algo in enumerate(algos):
        for j, (key, label, log) in enumerate(METRICS):
            ax = axes[i][j]
            for variant, curves in runs[algo].items():
                for k, pts in enumerate(curves):
                    x = np.array([p["timesteps"] for p in pts]) / 1e6
                    y = np.array([p[key] for p in pts])
                    ax.plot(x, y, color=colours.get(variant, "k"), alpha=0.8,
                            label=variant if k == 0 else None)  # fmt: skip
            if log:
                ax.set_yscale("log")
            ax.set_title(f"{algo.upper()}: {label}", fontsize=9)
            ax.set_xlabel("env steps [M]", fontsize=8)
            ax.tick_params(labelsize=7)
        axes[i][0].legend(fontsize=7)
    fig.tight_layout()
    Path(args.figure).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.figure, dpi=110)
    print(f"wrote {args.figure}")
    print(
        "| algo | map | seed runs | steps | success | p95 [deg] | median / worst min m | drift [deg] | effort |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for algo in algos:
        for variant, curves in runs[algo].items():
            last = [c[-1] for c in curves]

            def col(key: str, fmt: str, last: list[dict[str, float]] = last) -> str:
                return " / ".join(format(p[key], fmt) for p in last)

            print(
                f"| {algo} | {variant} | {len(curves)} | {col('timesteps', 'd')} | "
                f"{col('success_rate', '.2f')} | {col('final_error_deg_p95', '.3g')} | "
                f"{col('min_singularity_measure_median', '.3f')}; {col('min_singularity_measure_min', '.3f')} | "
                f"{col('final_gimbal_drift_deg_median', '.3g')} | {col('gimbal_effort_rad2_per_s_mean', '.3g')} |"
            )
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    t = sub.add_parser("train")
    t.add_argument("--algo", choices=("ppo", "sac"), required=True)
    t.add_argument("--variant", choices=sorted(VARIANTS), required=True)
    t.add_argument("--seed", type=int, default=1)
    t.add_argument("--timesteps", type=int, default=3_000_000)
    t.add_argument("--points", type=int, default=10)
    t.add_argument("--eval-episodes", type=int, default=24)
    t.add_argument("--eval-seed", type=int, default=8_100_000)
    t.add_argument("--max-minutes", type=float, default=None)
    t.add_argument("--out", default="runs/action_range")
    q = sub.add_parser("plot")
    q.add_argument("root")
    q.add_argument("--figure", default="docs/figures/action_range.png")
    args = p.parse_args(argv)
    return cmd_train(args) if args.cmd == "train" else cmd_plot(args)


if __name__ == "__main__":
    raise SystemExit(main())

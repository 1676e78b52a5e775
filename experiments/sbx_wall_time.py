"""Does SBX's SAC (JAX) reach the SAC agents' result in less wall time than SB3's?

Trains SBX's SAC with the config of the ``sac`` agents (retired from training/pretrained;
``sac`` is kept as test data in tests/data/agents) (``training/configs/sac.yml``:
CMGSlew-v0, yaw offsets, 4 native batched envs, observations normalized, 128x128, one
gradient step per env step), the env built as ``cmg-gym train`` builds it. Every
``--eval-every`` steps the model is exported to the safe format (``training.agents.sbx``) and
evaluated on the training's fixed evaluation set (16 episodes from seed 10000, as
``summary.json``'s ``final_eval_success_rate``) and on the paper's slew (the agents'
target: within 1 deg, at rest, ``min m > 0.1``), through the compiled path. Stops when
both are met (the ``sac``/``sac_s1`` result, docs/agents.md) or at ``--max-minutes``.
Prints and
writes (``--json``) each evaluation with the training wall time so far (the evaluations'
own time excluded) and the steps per second.

``--sb3`` trains SB3's SAC the same way instead, for a throughput figure under the same
machine load (the SAC agents' wall times were measured under other loads).

    python experiments/sbx_wall_time.py [--seed 1] [--max-minutes 35] [--json PATH] [--sb3]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path
from typing import Any

from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecNormalize

from cmg_gym.io import write_json
from training.learning.train import (
    EVAL_SEED,
    TrainSpec,
    default_config_path,
    final_evaluation,
    make_env,
    paper_slew_check,
    read_env_config,
)

EVAL_EPISODES = 16


class Milestones(BaseCallback):
    """Evaluate every ``every`` steps; stop when the target is met or time is up."""

    def __init__(self, every: int, max_s: float, export: Any, out: Path, log: list) -> None:
        super().__init__()
        self.every, self.max_s, self.export, self.out, self.log = every, max_s, export, out, log
        self.start = time.monotonic()
        self.eval_s = 0.0
        self.next = every

    def _on_step(self) -> bool:
        train_s = time.monotonic() - self.start - self.eval_s
        if self.num_timesteps < self.next:
            if train_s < self.max_s:
                return True
            self.log.append(
                {"timesteps": int(self.num_timesteps), "train_wall_time_s": train_s,
                 "steps_per_s": self.num_timesteps / train_s, "stopped": "max-minutes"}
            )  # fmt: skip
            print(f"{self.num_timesteps:>8d} steps  {train_s / 60:6.1f} min  "
                  f"{self.num_timesteps / train_s:6.0f} steps/s  (time is up)", flush=True)  # fmt: skip
            return False
        self.next += self.every
        t0 = time.monotonic()
        self.export(self.model, self.out)
        evaluation = final_evaluation(self.out, EVAL_EPISODES)
        paper = paper_slew_check(self.out)
        self.eval_s += time.monotonic() - t0
        row = {
            "timesteps": int(self.num_timesteps),
            "train_wall_time_s": train_s,
            "steps_per_s": self.num_timesteps / train_s,
            "final_eval_success_rate": evaluation["final_eval_success_rate"],
            "final_eval_mean_return": evaluation["final_eval_mean_return"],
            "paper_final_error_deg": paper["paper_final_error_deg"],
            "paper_target_met": paper["paper_target_met"],
        }
        self.log.append(row)
        print(
            f"{row['timesteps']:>8d} steps  {train_s / 60:6.1f} min  "
            f"{row['steps_per_s']:6.0f} steps/s  success {row['final_eval_success_rate']:.0%}  "
            f"paper {row['paper_final_error_deg']:.3g} deg  target {row['paper_target_met']}",
            flush=True,
        )
        met = row["final_eval_success_rate"] == 1.0 and row["paper_target_met"]
        return not met and train_s < self.max_s


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--max-minutes", type=float, default=35.0)
    p.add_argument("--eval-every", type=int, default=50_000)
    p.add_argument("--timesteps", type=int, default=1_000_000)
    p.add_argument("--sb3", action="store_true", help="SB3's SAC instead of SBX's")
    p.add_argument("--json", default=None, metavar="PATH")
    args = p.parse_args(argv)
    env_id, hp = read_env_config(default_config_path("sac", False))
    spec = TrainSpec.from_hyperparams("sac", hp, env_id=env_id)
    venv = VecNormalize(make_env(spec, spec.n_envs, args.seed), **spec.normalize)
    kwargs = {**spec.algo_arguments(venv.action_space), "seed": args.seed, "verbose": 0}
    if args.sb3:
        import torch
        from stable_baselines3 import SAC

        from training.agents.format import model_exporter

        torch.set_num_threads(1)
        model = SAC(spec.policy, venv, device="cpu", **kwargs)
        export = model_exporter("sac", env_id, spec.env_kwargs, None, None)
    else:
        # One XLA thread, as SB3 gets one torch thread: the two cores are shared.
        os.environ.setdefault(
            "XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
        )
        from sbx import SAC

        from training.agents.sbx import export_sbx_sac

        model = SAC(spec.policy, venv, **kwargs)

        def export(m: Any, out: Path) -> Path:
            return export_sbx_sac(m, out, env_id=env_id, env_kwargs=spec.env_kwargs)

    log: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory() as tmp:
        cb = Milestones(args.eval_every, 60 * args.max_minutes, export, Path(tmp), log)
        model.learn(args.timesteps, callback=cb)
    report = {
        "library": "sb3" if args.sb3 else "sbx",
        "config": str(default_config_path("sac", False)),
        "seed": args.seed,
        "eval_episodes": EVAL_EPISODES,
        "eval_seed": EVAL_SEED,
        "evaluations": log,
    }
    if args.json:
        print(f"wrote {write_json(args.json, report)}")


if __name__ == "__main__":
    main()

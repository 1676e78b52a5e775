"""Two ways to run ``cmg-gym tune``'s trials on Ray, measured side by side in one run.

1. Optuna's storage with Ray as the launcher (what ``cmg-gym tune --ray`` does):
   ``--workers`` search workers, each ``training.learning.tune.tune``'s loop on the study database.
2. Ray Tune with its ``OptunaSearch`` searcher on a study in the same kind of database:
   the driver asks Optuna for each trial's point (our search space, define-by-run) and
   Ray Tune runs each trial as a Tune trial of the same objective.

Both run the same tiny trials (the same base config, space and steps) on a local Ray
instance of ``--cpus`` CPUs, two at a time, and the script prints the wall time and the
time per trial of each::

    .venv/bin/python experiments/tune_launchers.py --trials 6 --timesteps 1024

Writes only under ``--out`` (default a temporary directory). Ray Tune needs the
``rllib`` extra's packages (pandas, pyarrow, tensorboardX).
"""

from __future__ import annotations

import argparse
import functools
import sys
import tempfile
import time
from pathlib import Path

import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

TINY = {
    "n_timesteps": 1024,
    "policy": "MlpPolicy",
    "n_envs": 2,
    "n_steps": 64,
    "batch_size": 64,
    "n_epochs": 2,
    "policy_kwargs": "dict(net_arch=dict(pi=[8, 8], vf=[8, 8]))",
    "env_kwargs": {"scenario": "paper_yaw_offset", "horizon": 10.0},
}
SPACE = {
    "ppo": {
        "learning_rate": {"float": [1.0e-4, 1.0e-3], "log": True},
        "gamma": {"choices": [0.99, 0.995]},
        "net_width": {"choices": [8, 16]},
    }
}


def define_by_run(trial, search: dict) -> None:
    """The search space for ``OptunaSearch``: the same points as ``cmg-gym tune``'s."""
    from training.learning.tune import sample_params

    sample_params(trial, search)


def tune_trial(config: dict, base: dict, out: str, steps: int) -> None:
    """A Ray Tune trial: the same run as a ``cmg-gym tune`` trial, its value reported."""
    from ray import tune as ray_tune

    from training.learning.train import TrainSpec, train
    from training.learning.tune import trial_hyperparams

    spec = TrainSpec.from_hyperparams("ppo", base, env_id="CMGSlew-v0")
    hp = trial_hyperparams("ppo", base, config, spec.algo_kwargs.get("policy_kwargs") or {})
    run = Path(out) / f"tune_{time.monotonic_ns()}"
    run.mkdir(parents=True)
    (run / "config.yml").write_text(yaml.safe_dump({"CMGSlew-v0": hp}, sort_keys=False))
    summary = train("ppo", config=run / "config.yml", timesteps=steps, out=run / "seed_0",
                    eval_episodes=2, eval_every=512, progress=False, command="t")  # fmt: skip
    ray_tune.report({"value": summary["final_eval_mean_return"]})


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--trials", type=int, default=6)
    p.add_argument("--timesteps", type=int, default=1024)
    p.add_argument("--cpus", type=int, default=2)
    p.add_argument("--out", default=None)
    args = p.parse_args(argv)
    import optuna
    import ray
    from ray import tune as ray_tune
    from ray.tune.search.optuna import OptunaSearch

    from training.learning.tune import open_storage, read_space, tune_on_ray

    out = Path(args.out or tempfile.mkdtemp(prefix="tune-launchers-")).resolve()
    out.mkdir(parents=True, exist_ok=True)
    config, space = out / "tiny.yml", out / "space.yml"
    config.write_text(yaml.safe_dump({"CMGSlew-v0": TINY}))
    space.write_text(yaml.safe_dump(SPACE))
    search = read_space(space, "ppo")
    ray.init(address="local", num_cpus=args.cpus, include_dashboard=False, logging_level="ERROR")
    try:
        began = time.monotonic()
        tune_on_ray(
            "ppo", True, args.cpus, config=config, space=space, trials=args.trials,
            timesteps=args.timesteps, eval_every=512, eval_episodes=2, out=out / "optuna",
            sampler="random", pruner="none",
        )  # fmt: skip
        ours = time.monotonic() - began
        began = time.monotonic()
        searcher = OptunaSearch(
            space=functools.partial(define_by_run, search=search), metric="value",
            mode="max", storage=open_storage(f"sqlite:///{out / 'raytune.db'}"),
            study_name="raytune", sampler=optuna.samplers.RandomSampler(),
        )  # fmt: skip
        trainable = ray_tune.with_parameters(
            tune_trial, base=TINY, out=str(out / "raytune"), steps=args.timesteps
        )
        ray_tune.Tuner(
            ray_tune.with_resources(trainable, {"cpu": 1}),
            tune_config=ray_tune.TuneConfig(
                search_alg=searcher, num_samples=args.trials, max_concurrent_trials=args.cpus
            ),
            run_config=ray_tune.RunConfig(storage_path=str(out / "ray_results"), verbose=0),
        ).fit()
        theirs = time.monotonic() - began
    finally:
        ray.shutdown()
    print(
        f"{args.trials} trials of {args.timesteps} steps, {args.cpus} at a time: Optuna storage "
        f"+ Ray tasks {ours:.0f} s ({ours / args.trials:.1f} s per trial); Ray Tune + "
        f"OptunaSearch {theirs:.0f} s ({theirs / args.trials:.1f} s per trial)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

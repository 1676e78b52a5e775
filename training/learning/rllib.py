"""RLlib's PPO on the cmg-gym envs: the path for multi-node training at scale.

RLlib (Ray's RL library, its current API stack: ``RLModule``, ``Learner``,
``EnvRunner``) builds the env by its Gymnasium id, ``"cmg_gym:CMGSlew-v1"`` (the
module before the colon is imported on every worker, which registers the ids), so
nothing is wrapped or re-registered. Each env runner steps its envs through
``gymnasium.make_vec(..., vectorization_mode="vector_entry_point")``: our native batched
env (one compiled call for all of a runner's spacecraft), not Gymnasium's
``SyncVectorEnv`` of single envs; both give the same episodes.

What RLlib brings that SB3 does not: env runners (rollout workers) and learners as
Ray actors on any number of nodes, so sampling scales past one machine; SB3 samples in
its own process (or SubprocVecEnv's on the same machine). What it costs: RLlib's
per-step pipeline (connectors, a module call per step) dominates its sampling, so our
batched env speeds it up far less than it speeds SB3 (docs/cluster.md has the figures).

:func:`ppo_config` is the config; :func:`train_ppo` runs iterations and saves an
RLlib checkpoint; :class:`RLlibPolicy` acts from a checkpoint's module with SB3's
``predict``, so :func:`baselines.evaluation.evaluate` scores it like any other policy.
``python -m training.learning.rllib --iterations N --out DIR [--ray ADDRESS]`` runs it.
Needs the ``rllib`` extra (``pip install 'cmg-gym[rllib]'``).
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from baselines.cluster import RayTarget, add_ray_argument, ray_runner
from cmg_gym.io import write_json

MODULE_PATH = ("learner_group", "learner", "rl_module", "default_policy")
"""Where an algorithm checkpoint keeps the trained module."""


def ppo_config(
    env_id: str = "CMGSlew-v1",
    env_kwargs: dict[str, Any] | None = None,
    *,
    env_runners: int = 1,
    envs_per_runner: int = 16,
    rollout_length: int = 250,
    train_batch: int = 4000,
    minibatch: int = 500,
    epochs: int = 4,
    hidden: tuple[int, ...] = (64, 64),
    seed: int = 0,
) -> Any:
    """RLlib's ``PPOConfig`` for ``env_id`` (a cmg-gym id) with ``env_kwargs``: ``env_runners``
    rollout workers (Ray actors, on any node) of ``envs_per_runner`` batched envs each,
    ``train_batch`` env steps per iteration in minibatches of ``minibatch``."""
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig

    return (
        PPOConfig()
        .environment(f"cmg_gym:{env_id}", env_config=dict(env_kwargs or {}))
        .env_runners(
            num_env_runners=env_runners,
            num_envs_per_env_runner=envs_per_runner,
            rollout_fragment_length=rollout_length,
            gym_env_vectorize_mode="vector_entry_point",
        )
        .training(
            train_batch_size_per_learner=train_batch, minibatch_size=minibatch, num_epochs=epochs
        )  # fmt: skip
        .rl_module(model_config=DefaultModelConfig(fcnet_hiddens=list(hidden)))
        .debugging(seed=seed)
    )


def train_ppo(
    iterations: int,
    out: str | Path,
    *,
    ray: RayTarget = True,
    log: Any = print,
    **config_kwargs: Any,
) -> dict[str, Any]:
    """``iterations`` PPO iterations (:func:`ppo_config` with ``config_kwargs``) on a Ray
    cluster (``ray``: ``True`` for a local instance, or an address); the algorithm's
    checkpoint in ``out``. Returns a summary: each iteration's mean episode return (over
    the episodes that ended in it; ``None`` where none did), env steps, the checkpoint
    and the wall time."""
    if isinstance(iterations, bool) or not isinstance(iterations, int) or iterations < 1:
        raise ValueError(f"iterations: must be an integer >= 1, got {iterations!r}")
    out_dir = Path(out).resolve()
    start = time.monotonic()
    returns: list[float | None] = []
    with ray_runner(ray, progress=False):
        algo = ppo_config(**config_kwargs).build_algo()
        try:
            for i in range(iterations):
                runners = algo.train()["env_runners"]
                value = runners.get("episode_return_mean")
                returns.append(float(value) if value is not None and math.isfinite(value) else None)
                log(f"iteration {i + 1}: episode return mean {returns[-1]}, "
                    f"{int(runners['num_env_steps_sampled_lifetime'])} env steps")  # fmt: skip
            checkpoint = algo.save_to_path(str(out_dir))
            steps = int(runners["num_env_steps_sampled_lifetime"])
        finally:
            algo.stop()
    return {
        "iterations": iterations,
        "episode_return_mean": returns,
        "env_steps": steps,
        "checkpoint": str(checkpoint),
        "module": str(Path(checkpoint, *MODULE_PATH)),
        "wall_time_s": time.monotonic() - start,
    }


class RLlibPolicy:
    """The deterministic policy of an RLlib checkpoint's module (the mean of its Gaussian,
    clipped to the action box) with SB3's ``predict``; loads no Ray runtime."""

    def __init__(self, checkpoint: str | Path) -> None:
        from ray.rllib.core.rl_module.rl_module import RLModule

        path = Path(checkpoint)
        module_dir = path if (path / "module_state.pkl").exists() else path.joinpath(*MODULE_PATH)
        if not module_dir.is_dir():
            raise FileNotFoundError(f"policy: no RLlib module in {path}")
        self.module = RLModule.from_checkpoint(module_dir)
        self.name = path.name

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        import torch

        obs = np.asarray(observation, dtype=np.float32)
        batch = obs[None] if obs.ndim == 1 else obs
        with torch.no_grad():
            dist = self.module.forward_inference({"obs": torch.from_numpy(batch)})
        inputs = dist["action_dist_inputs"].numpy()
        mean = inputs[:, : inputs.shape[1] // 2]  # a diagonal Gaussian: means, then log stds
        action = np.clip(mean, -1.0, 1.0).astype(np.float32)
        return (action[0] if obs.ndim == 1 else action), state


def main(argv: list[str] | None = None) -> int:
    """``python -m training.learning.rllib``: train PPO on CMGSlew-v1 with RLlib."""
    p = argparse.ArgumentParser(prog="python -m training.learning.rllib", description=__doc__.split("\n")[0])
    p.add_argument("--iterations", type=int, required=True)
    p.add_argument("--out", required=True, help="directory of the RLlib checkpoint")
    p.add_argument("--env-id", default="CMGSlew-v1")
    p.add_argument("--scenario", default="random")
    p.add_argument("--env-runners", type=int, default=1, help="rollout workers (Ray actors)")
    p.add_argument("--envs-per-runner", type=int, default=16)
    p.add_argument("--train-batch", type=int, default=4000, help="env steps per iteration")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", default=None, metavar="PATH")
    add_ray_argument(p, "run the env runners and the learner")
    args = p.parse_args(argv)
    summary = train_ppo(
        args.iterations, args.out, ray=args.ray if args.ray is not None else True,
        env_id=args.env_id, env_kwargs={"scenario": args.scenario},
        env_runners=args.env_runners, envs_per_runner=args.envs_per_runner,
        train_batch=args.train_batch, minibatch=min(500, args.train_batch), seed=args.seed,
    )  # fmt: skip
    print(f"checkpoint: {summary['checkpoint']} ({summary['env_steps']} env steps in "
          f"{summary['wall_time_s']:.0f} s)")  # fmt: skip
    if args.json:
        write_json(args.json, summary)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

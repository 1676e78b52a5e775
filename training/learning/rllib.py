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

An action map (:mod:`training.agents.action_map`, ``action_map=``): the env is then
RLlib's env class :class:`MappedEnv`, the same native batched env under a Gymnasium
``VectorActionWrapper`` that maps the module's actions, so RLlib learns in the agent's
units while the env stays the hardware's; the checkpoint records the map
(:data:`RECORD_FILE`) and :class:`RLlibPolicy` applies it after its clip.
``python -m training.learning.rllib --iterations N --out DIR [--ray ADDRESS]`` runs it.
Needs the ``rllib`` extra (``pip install 'cmg-gym[rllib]'``).
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from baselines.cluster import RayTarget, add_ray_argument, ray_runner
from cmg_gym.io import read_json_object, write_json
from training.agents.action_map import (
    IDENTITY,
    ActionMap,
    ActionMapWrapper,
    action_map_json,
    parse_action_map,
)

MODULE_PATH = ("learner_group", "learner", "rl_module", "default_policy")
"""Where an algorithm checkpoint keeps the trained module."""
RECORD_FILE = "cmg_gym.json"
"""What a checkpoint of :func:`train_ppo` records beside RLlib's files: env id, env kwargs
and the action map."""


class _MappedVectorEnv(gym.vector.VectorActionWrapper):
    """A batched env whose actions are mapped by an :class:`ActionMap`."""

    def __init__(self, env: gym.vector.VectorEnv, action_map: ActionMap) -> None:
        super().__init__(env)
        self.action_map = action_map

    def actions(self, actions: Any) -> np.ndarray:
        return self.action_map.apply(actions)


class MappedEnvCreator:
    """RLlib's env creator of ``env_id`` with an action map: called with the env config
    (and ``num_envs`` for the batched env, RLlib's ``vector_entry_point`` path) it builds
    the native batched env, or one env, with the map outside it. A plain class, so that
    Ray pickles it to every env runner."""

    def __init__(self, env_id: str, action_map: ActionMap) -> None:
        self.env_id, self.action_map = env_id, action_map

    def __call__(self, env_config: dict[str, Any]) -> Any:
        import cmg_gym  # noqa: F401  (registers the env ids in this worker)

        kwargs = dict(env_config)
        num_envs = kwargs.pop("num_envs", None)
        if num_envs is None:
            env = gym.make(self.env_id, **kwargs)
            return ActionMapWrapper(env, self.action_map.kind, self.action_map.scale)
        venv = gym.make_vec(
            self.env_id, num_envs=num_envs, vectorization_mode="vector_entry_point", **kwargs
        )
        return _MappedVectorEnv(venv, self.action_map)


ENV_ID_KEY = "cmg_gym_env_id"
ACTION_MAP_KEY = "cmg_gym_action_map"
"""The keys of :class:`MappedEnv`'s env config beside the env kwargs."""


class MappedEnv:
    """RLlib's env "class" for a cmg-gym env with an action map: RLlib accepts an env id
    string or a class, and calls the class with the env config (plus ``num_envs`` for the
    batched env), so constructing this builds the env with :class:`MappedEnvCreator` from
    the config's :data:`ENV_ID_KEY` and :data:`ACTION_MAP_KEY` and returns it. Everything
    the workers need travels in the env config; nothing is registered."""

    def __new__(cls, env_config: dict[str, Any]) -> Any:  # type: ignore[misc]
        kwargs = dict(env_config)
        env_id = kwargs.pop(ENV_ID_KEY)
        amap = parse_action_map(kwargs.pop(ACTION_MAP_KEY), "rllib: action_map")
        return MappedEnvCreator(env_id, amap)(kwargs)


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
    action_map: ActionMap | dict[str, Any] | None = None,
) -> Any:
    """RLlib's ``PPOConfig`` for ``env_id`` (a cmg-gym id) with ``env_kwargs``: ``env_runners``
    rollout workers (Ray actors, on any node) of ``envs_per_runner`` batched envs each,
    ``train_batch`` env steps per iteration in minibatches of ``minibatch``; ``action_map``
    (``None``: the identity, the env by its id as before) maps the module's actions."""
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig

    amap = parse_action_map(action_map, "rllib: action_map")
    env: Any = f"cmg_gym:{env_id}"
    env_config = dict(env_kwargs or {})
    if not amap.is_identity:
        env = MappedEnv
        env_config |= {ENV_ID_KEY: env_id, ACTION_MAP_KEY: amap.to_json()}
    return (
        PPOConfig()
        .environment(env, env_config=env_config)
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
    amap = parse_action_map(config_kwargs.get("action_map"), "rllib: action_map")
    write_json(
        Path(checkpoint) / RECORD_FILE,
        {
            "env_id": config_kwargs.get("env_id", "CMGSlew-v1"),
            "env_kwargs": dict(config_kwargs.get("env_kwargs") or {}),
            "action_map": action_map_json(amap),
        },
    )
    return {
        "action_map": action_map_json(amap),
        "iterations": iterations,
        "episode_return_mean": returns,
        "env_steps": steps,
        "checkpoint": str(checkpoint),
        "module": str(Path(checkpoint, *MODULE_PATH)),
        "wall_time_s": time.monotonic() - start,
    }


class RLlibPolicy:
    """The deterministic policy of an RLlib checkpoint's module (the mean of its Gaussian,
    clipped to the action box, then the action map) with SB3's ``predict``; loads no Ray
    runtime. The map is the one the checkpoint records (:data:`RECORD_FILE`), else
    ``action_map`` (default: the identity); both given must agree."""

    def __init__(
        self, checkpoint: str | Path, action_map: ActionMap | dict[str, Any] | None = None
    ) -> None:
        from ray.rllib.core.rl_module.rl_module import RLModule

        path = Path(checkpoint)
        module_dir = path if (path / "module_state.pkl").exists() else path.joinpath(*MODULE_PATH)
        if not module_dir.is_dir():
            raise FileNotFoundError(f"policy: no RLlib module in {path}")
        given = None if action_map is None else parse_action_map(action_map, "action_map")
        record = path / RECORD_FILE
        self.action_map = given or IDENTITY
        if record.is_file():
            recorded = parse_action_map(
                read_json_object(record, "policy").get("action_map"),
                f"policy: {record}: action_map",
            )
            if given is not None and action_map_json(given) != action_map_json(recorded):
                raise ValueError(
                    f"policy: {record} records the action map {action_map_json(recorded)}, "
                    f"not {action_map_json(given)}"
                )
            self.action_map = recorded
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
        action = self.action_map.apply(np.clip(mean, -1.0, 1.0).astype(np.float32))
        return (action[0] if obs.ndim == 1 else action), state


def main(argv: list[str] | None = None) -> int:
    """``python -m training.learning.rllib``: train PPO on CMGSlew-v1 with RLlib."""
    p = argparse.ArgumentParser(
        prog="python -m training.learning.rllib", description=__doc__.split("\n")[0]
    )
    p.add_argument("--iterations", type=int, required=True)
    p.add_argument("--out", required=True, help="directory of the RLlib checkpoint")
    p.add_argument("--env-id", default="CMGSlew-v1")
    p.add_argument("--scenario", default="random")
    p.add_argument("--env-runners", type=int, default=1, help="rollout workers (Ray actors)")
    p.add_argument("--envs-per-runner", type=int, default=16)
    p.add_argument("--train-batch", type=int, default=4000, help="env steps per iteration")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--action-map", default=None, metavar="JSON",
        help='the agent\'s action map, e.g. \'{"kind": "cubic", "scale": 0.02}\' (default: identity)',
    )  # fmt: skip
    p.add_argument("--json", default=None, metavar="PATH")
    add_ray_argument(p, "run the env runners and the learner")
    args = p.parse_args(argv)
    summary = train_ppo(
        args.iterations, args.out, ray=args.ray if args.ray is not None else True,
        env_id=args.env_id, env_kwargs={"scenario": args.scenario},
        env_runners=args.env_runners, envs_per_runner=args.envs_per_runner,
        train_batch=args.train_batch, minibatch=min(500, args.train_batch), seed=args.seed,
        action_map=None if args.action_map is None else json.loads(args.action_map),
    )  # fmt: skip
    print(f"checkpoint: {summary['checkpoint']} ({summary['env_steps']} env steps in "
          f"{summary['wall_time_s']:.0f} s)")  # fmt: skip
    if args.json:
        write_json(args.json, summary)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

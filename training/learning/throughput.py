"""SB3 PPO training throughput on the native batched env vs SB3's own vectorization.

``run()`` follows the ``cmg_gym.benchmarks`` entry-point contract of ``cmg-gym bench``;
``python -m training.learning.throughput`` prints the same figures. Each measurement is PPO's
``learn`` (rollouts and updates, one torch thread) over ``steps`` env steps with
``n_envs`` envs, on :class:`training.learning.vec_env.SB3VecEnv`, ``DummyVecEnv`` and
``SubprocVecEnv`` of the single env, after a short warm-up; and each backend's
``VecEnv.step`` alone (random actions), the part the native env speeds up.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv, VecMonitor

from training.learning.vec_env import ENV_ID, SB3VecEnv


def _ppo_steps_per_s(venv: VecEnv, steps: int, n_steps: int) -> float:
    model = PPO(
        "MlpPolicy", venv, n_steps=n_steps, batch_size=n_steps * venv.num_envs // 4,
        n_epochs=10, seed=0, device="cpu", verbose=0,
    )  # fmt: skip
    model.learn(n_steps * venv.num_envs)  # warm-up: numba compile, torch init
    start = time.perf_counter()
    model.learn(steps, reset_num_timesteps=False)
    return steps / (time.perf_counter() - start)


def _vec_steps_per_s(venv: VecEnv, steps: int) -> float:
    """Env steps per second of ``step()`` alone with fixed random actions."""
    actions = np.random.default_rng(0).uniform(-1, 1, (64, venv.num_envs, 4)).astype(np.float32)
    venv.reset()
    for a in actions[:8]:
        venv.step(a)
    calls = max(steps // venv.num_envs, 1)
    start = time.perf_counter()
    for k in range(calls):
        venv.step(actions[k % 64])
    return calls * venv.num_envs / (time.perf_counter() - start)


def measure(n_envs: int = 16, steps: int = 65_536, n_steps: int = 256) -> dict[str, float]:
    """PPO training env steps per second on each backend (``<name>``), and the vec env's
    own ``step()`` throughput (``<name>_step``)."""
    torch.set_num_threads(1)
    out = {}
    backends = {
        "native": lambda: VecMonitor(SB3VecEnv(n_envs)),
        "dummy": lambda: make_vec_env(ENV_ID, n_envs=n_envs, vec_env_cls=DummyVecEnv),
        "subproc": lambda: make_vec_env(ENV_ID, n_envs=n_envs, vec_env_cls=SubprocVecEnv),
    }
    for name, build in backends.items():
        venv = build()
        try:
            out[f"{name}_step"] = _vec_steps_per_s(venv, steps)
            out[name] = _ppo_steps_per_s(venv, steps, n_steps)
        finally:
            venv.close()
    return out


def run() -> list[dict[str, Any]]:
    """Benchmarks for ``cmg-gym bench``: PPO steps/s per backend and the native speed-up."""
    n = 16
    fps = measure(n_envs=n)
    rows = []
    for name in ("native", "dummy", "subproc"):
        for key, what in ((name, "SB3 PPO training"), (f"{name}_step", "VecEnv.step only")):
            rows.append(
                {
                    "key": f"{'ppo' if key == name else 'vec_step'}_{name}_{n}_envs_steps_per_s",
                    "label": f"{what}, {n} envs, {name} vec env",
                    "value": fps[key],
                    "unit": "steps/s",
                    "target": "> dummy" if name == "native" else "reference",
                    "met": fps[key] > fps[key.replace("native", "dummy")]
                    if name == "native"
                    else True,
                }
            )
    rows.append(
        {
            "key": "ppo_native_speedup_vs_subproc",
            "label": "native batched env speed-up over SubprocVecEnv (PPO training)",
            "value": fps["native"] / fps["subproc"],
            "unit": "x",
            "target": "> 1",
            "met": fps["native"] > fps["subproc"],
        }
    )
    return rows


if __name__ == "__main__":
    for row in run():
        print(f"{row['label']}: {row['value']:.0f} {row['unit']} (target {row['target']})")

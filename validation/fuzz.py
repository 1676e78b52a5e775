"""Fuzz the batched envs: random, bang-bang and out-of-range actions over every scenario,
both versions and all task features; every observation must stay finite and inside the
observation space, every reward and ``info`` array finite.

    .venv/bin/python -m validation.fuzz --env-steps 1000000   # the figure of docs/validation.md

``tests/test_fuzz.py`` runs it with >= 10^5 env-steps in CI.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Iterator
from typing import Any

import gymnasium as gym
import numpy as np

import cmg_gym  # noqa: F401
from cmg_gym.scenarios import SCENARIOS

FEATURES = {
    "model_uncertainty": {"inertia": 0.5, "wheel_momentum": 0.2, "pyramid_angle_deg": 5.0},
    "sensing": {
        "attitude_noise_deg": 0.5,
        "attitude_bias_deg": 1.0,
        "rate_noise": 1e-3,
        "rate_bias": 1e-3,
    },  # fmt: skip
    "disturbance": {"constant_torque": 30.0, "gravity_gradient_rate": 0.0011},
    "actuator": {"lag_time_constant": 1.0, "max_gimbal_acceleration": 1.0, "rate_noise": 0.01},
    "fault": {"probability": 0.5, "time_min": 0.0, "time_max": 100.0},
}


def _actions(rng: np.random.Generator, n: int, kind: str) -> np.ndarray:
    if kind == "uniform":
        return rng.uniform(-1.0, 1.0, (n, 4))
    if kind == "bang":
        return rng.choice([-1.0, 1.0], (n, 4))
    # out of range: clipped by the env; mixed magnitudes up to 1e9
    return rng.choice([-1.0, 1.0], (n, 4)) * 10.0 ** rng.uniform(0, 9, (n, 4))


def _nonfinite(tree: Any, path: str) -> Iterator[str]:
    """Paths of arrays holding NaN/inf in a nested info dict (masks and ``fault_time``,
    NaN by design where no fault was drawn, are skipped)."""
    if isinstance(tree, dict):
        for k, v in tree.items():
            if not k.startswith("_") and k != "fault_time":
                yield from _nonfinite(v, f"{path}.{k}")
        return
    arr = np.asarray(tree)
    if arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
        yield path


def fuzz(
    env_steps: int, num_envs: int = 64, seed: int = 0, progress: bool = False
) -> dict[str, Any]:
    """Run about ``env_steps`` env-steps spread over the cases; return counts and failures."""
    cases = [("CMGSlew-v0", s, {}) for s in SCENARIOS]
    cases += [("CMGSlew-v1", s, {}) for s in ("paper_yaw_offset", "random")]
    cases += [("CMGSlew-v1", "random", {name: kw}) for name, kw in FEATURES.items()]
    cases += [("CMGSlew-v0", "random", dict(FEATURES))]
    kinds = ("uniform", "bang", "huge")
    per_case = max(env_steps // (len(cases) * num_envs), 1)
    rng = np.random.default_rng(seed)
    failures: list[str] = []
    done_steps = 0
    t0 = time.perf_counter()
    for c, (env_id, scenario, kwargs) in enumerate(cases):
        envs = gym.make_vec(env_id, num_envs=num_envs, scenario=scenario, **kwargs)
        space = envs.observation_space
        obs, info = envs.reset(seed=seed + 1000 * c)
        label = f"{env_id}/{scenario}/{','.join(kwargs) or 'nominal'}"
        for k in range(per_case):
            kind = kinds[(k // 50) % len(kinds)]
            obs, reward, term, trunc, info = envs.step(_actions(rng, num_envs, kind))
            bad = list(_nonfinite(info, "info"))
            if not space.contains(obs):
                bad.append("observation outside the space")
            if not np.all(np.isfinite(reward)):
                bad.append("reward")
            if bad:
                failures.append(f"{label} step {k} ({kind}): {', '.join(bad[:3])}")
                break
        done_steps += per_case * num_envs
        envs.close()
        if progress:
            print(f"{label}: {per_case * num_envs} env-steps, {len(failures)} failures so far")
    return {
        "env_steps": done_steps,
        "cases": len(cases),
        "failures": failures,
        "wall_time_s": time.perf_counter() - t0,
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env-steps", type=int, default=100_000)
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    out = fuzz(args.env_steps, args.num_envs, args.seed, progress=True)
    print(
        f"{out['env_steps']} env-steps over {out['cases']} cases in {out['wall_time_s']:.0f} s: "
        f"{len(out['failures'])} failures"
    )
    for f in out["failures"]:
        print("  " + f)
    raise SystemExit(1 if out["failures"] else 0)


if __name__ == "__main__":
    main()

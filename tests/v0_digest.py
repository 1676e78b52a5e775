"""Digests of CMGSlew and CMGSteering trajectories through the public API only, to pin each
registered id's behaviour.

``python -m tests.v0_digest`` prints the digests. ``tests/data/v0_digest.json`` holds
CMGSlew-v0's scenario cases (:data:`CASES`), recorded at commit c8fd78c before the
step-outcome refactor; ``tests/data/env_digest.json`` holds :data:`ENV_CASES` (CMGSlew-v1
and CMGSteering-v0 on every case, CMGSlew-v0 with each task feature), recorded at commit
90792fe before the fast paths of issue 17. ``tests/test_versions.py`` checks both.
Covered: every scenario, the single env and the batched env (both autoreset modes,
episodes running into the next), random actions, the termination option, each task
feature.

Re-recorded once, deliberately (issue 17): every case that resets to the ``"random"``
scenario (v0's ``random`` and ``terminate``; the ``random``, ``terminate`` and
``features_random`` cases of env_digest.json). Its sampler of zero-momentum gimbal
angles used numpy's sin/cos and LAPACK's solve, whose bits depend on the CPU (numpy's
float64 sin uses SVML on AVX-512 machines, libm elsewhere): the digests recorded at
c8fd78c did not reproduce on an AVX2 machine at all. The sampler is now compiled with
the kernel's own sin/cos and an explicit 3x3 solve (:mod:`cmg_gym.scenarios`): the same
draws and the same algorithm, the initial gimbal angles moved by rounding carried through
the Newton iteration (over 10^4 seeds: median 1e-15 rad, 99th percentile 3e-11 rad,
largest 1.2e-6 rad; one seed in 10^4 accepts another candidate;
``tests/test_scenarios.py`` compares it with the numpy reference), the rest of those
episodes unchanged. And CMGSteering-v0's cases were re-recorded when its law was compiled
(:mod:`baselines.steering_kernel`: explicit sums and an explicit solve where numpy used
BLAS and LAPACK), which the issue allows to move the rates by up to 1e-12 rad/s: the
episodes stay the same (gimbal angles within 1e-10 rad and rewards within 1e-11 over
400-step episodes against the numpy law, ``tests/test_v1.py``). Every other digest
stayed as recorded.
"""

from __future__ import annotations

import hashlib
import json

import gymnasium as gym
import numpy as np

import baselines  # noqa: F401  (registers CMGSteering-v0)
import cmg_gym  # noqa: F401

CASES = {
    "paper": {"scenario": "paper"},
    "paper_yaw_offset": {"scenario": "paper_yaw_offset"},
    "random": {"scenario": "random"},
    "x_axis_capture": {"scenario": "x_axis_capture"},
    "z_axis_saturation": {"scenario": "z_axis_saturation"},
    "terminate": {"scenario": "random", "terminate_on_singularity": 0.3, "horizon": 30.0},
    "short": {"scenario": "paper_yaw_offset", "horizon": 10.0, "dt": 0.25, "substeps": 3},
}
"""CMGSlew-v0's recorded cases (``tests/data/v0_digest.json``)."""

_FEATURES = {
    "model_uncertainty": {"inertia": 0.3, "wheel_momentum": 0.1, "pyramid_angle_deg": 2.0},
    "sensing": {
        "attitude_noise_deg": 0.01,
        "attitude_bias_deg": 0.05,
        "rate_noise": 1e-4,
        "rate_bias": 1e-4,
    },
    "disturbance": {"constant_torque": 1.0, "gravity_gradient_rate": 0.0011},
    "actuator": {"lag_time_constant": 0.3, "max_gimbal_acceleration": 1.0, "rate_noise": 1e-3},
    "fault": {"probability": 0.7, "time_min": 2.0, "time_max": 8.0},
}
# One feature at a time on the paper_yaw_offset scenario, 20 s episodes (resets within the
# 120 steps), and all of them together on random slews.
FEATURE_CASES = {
    **{
        f"feature_{name}": {"scenario": "paper_yaw_offset", "horizon": 20.0, name: value}
        for name, value in _FEATURES.items()
    },
    "features_random": {"scenario": "random", "horizon": 20.0, **_FEATURES},
}

ENV_CASES = {
    "CMGSlew-v0": FEATURE_CASES,
    "CMGSlew-v1": {**CASES, **FEATURE_CASES},
    "CMGSteering-v0": {
        **{k: CASES[k] for k in ("paper", "random", "x_axis_capture", "terminate", "short")},
        "features_random": FEATURE_CASES["features_random"],
    },
}
"""Cases of ``tests/data/env_digest.json``, by env id."""


def _feed(h: hashlib._Hash, value) -> None:
    if isinstance(value, dict):
        # The "termination" reward term is left out: where it is reported changed in the
        # step-outcome refactor (always present with terminate_on_singularity); its value
        # is in the reward, which is hashed.
        for k in sorted(set(value) - {"termination", "_termination"}):
            h.update(k.encode())
            _feed(h, value[k])
    else:
        h.update(np.ascontiguousarray(np.asarray(value, dtype=np.float64)).tobytes())


def single_digest(kwargs: dict, seed: int = 3, steps: int = 120, env_id: str = "CMGSlew-v0") -> str:
    env = gym.make(env_id, **kwargs)
    shape = env.action_space.shape
    rng = np.random.default_rng(seed)
    h = hashlib.sha256()
    obs, info = env.reset(seed=seed)
    _feed(h, obs)
    _feed(h, {k: v for k, v in info.items()})
    for _ in range(steps):
        obs, r, term, trunc, info = env.step(rng.uniform(-1.2, 1.2, shape).astype(np.float32))
        _feed(h, obs)
        _feed(h, [r, term, trunc])
        _feed(h, info)
        if term or trunc:
            obs, info = env.reset()
            _feed(h, obs)
            _feed(h, info)
    return h.hexdigest()


def vector_digest(
    kwargs: dict,
    mode: str,
    seed: int = 5,
    n: int = 6,
    steps: int = 120,
    env_id: str = "CMGSlew-v0",
) -> str:
    envs = gym.make_vec(env_id, num_envs=n, autoreset_mode=mode, **kwargs)
    shape = envs.action_space.shape
    rng = np.random.default_rng(seed)
    h = hashlib.sha256()
    obs, info = envs.reset(seed=seed)
    _feed(h, obs)
    _feed(h, info)
    for _ in range(steps):
        obs, r, term, trunc, info = envs.step(rng.uniform(-1.2, 1.2, shape).astype(np.float32))
        _feed(h, obs)
        _feed(h, [r, term, trunc])
        # final_info/final_obs (SAME_STEP) hashed too; masks as floats
        _feed(h, info)
    return h.hexdigest()


def case_digests(env_id: str, name: str, kwargs: dict) -> dict[str, str]:
    """The single-env digest and the batched one in each autoreset mode of one case."""
    out = {f"{env_id}/single/{name}": single_digest(kwargs, env_id=env_id)}
    for mode in ("NextStep", "SameStep"):
        out[f"{env_id}/vector_{mode}/{name}"] = vector_digest(kwargs, mode, env_id=env_id)
    return out


def digests() -> dict[str, str]:
    """CMGSlew-v0's :data:`CASES` (keys without the env id, as recorded)."""
    out = {}
    for name, kwargs in CASES.items():
        for key, value in case_digests("CMGSlew-v0", name, kwargs).items():
            out[key.removeprefix("CMGSlew-v0/")] = value
    return out


def env_digests() -> dict[str, str]:
    """Every case of :data:`ENV_CASES`."""
    out = {}
    for env_id, cases in ENV_CASES.items():
        for name, kwargs in cases.items():
            out.update(case_digests(env_id, name, kwargs))
    return out


if __name__ == "__main__":
    print(json.dumps({"v0_digest.json": digests(), "env_digest.json": env_digests()}, indent=2))

"""A digest of CMGSlew-v0 trajectories through the public API only, to pin v0's behaviour.

``python -m tests.v0_digest`` prints the digests; ``tests/data/v0_digest.json`` holds
the ones recorded at commit c8fd78c, before the step-outcome refactor (``tests/test_versions.py`` checks
them). Covered: every scenario, the single env and the batched env (both autoreset
modes, episodes running into the next), random actions, the termination option.
"""

from __future__ import annotations

import hashlib
import json

import gymnasium as gym
import numpy as np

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


def single_digest(kwargs: dict, seed: int = 3, steps: int = 120) -> str:
    env = gym.make("CMGSlew-v0", **kwargs)
    rng = np.random.default_rng(seed)
    h = hashlib.sha256()
    obs, info = env.reset(seed=seed)
    _feed(h, obs)
    _feed(h, {k: v for k, v in info.items()})
    for _ in range(steps):
        obs, r, term, trunc, info = env.step(rng.uniform(-1.2, 1.2, 4).astype(np.float32))
        _feed(h, obs)
        _feed(h, [r, term, trunc])
        _feed(h, info)
        if term or trunc:
            obs, info = env.reset()
            _feed(h, obs)
            _feed(h, info)
    return h.hexdigest()


def vector_digest(kwargs: dict, mode: str, seed: int = 5, n: int = 6, steps: int = 120) -> str:
    envs = gym.make_vec("CMGSlew-v0", num_envs=n, autoreset_mode=mode, **kwargs)
    rng = np.random.default_rng(seed)
    h = hashlib.sha256()
    obs, info = envs.reset(seed=seed)
    _feed(h, obs)
    _feed(h, info)
    for _ in range(steps):
        obs, r, term, trunc, info = envs.step(rng.uniform(-1.2, 1.2, (n, 4)).astype(np.float32))
        _feed(h, obs)
        _feed(h, [r, term, trunc])
        # final_info/final_obs (SAME_STEP) hashed too; masks as floats
        _feed(h, info)
    return h.hexdigest()


def digests() -> dict[str, str]:
    out = {}
    for name, kwargs in CASES.items():
        out[f"single/{name}"] = single_digest(kwargs)
        for mode in ("NextStep", "SameStep"):
            out[f"vector_{mode}/{name}"] = vector_digest(kwargs, mode)
    return out


if __name__ == "__main__":
    print(json.dumps(digests(), indent=2))

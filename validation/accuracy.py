"""Print the integration-accuracy table of docs/validation.md: RK4 error of CMGSlew-v0 over 150 s of
random gimbal rates, against a 256-substep reference run from the same start.

    .venv/bin/python -m validation.accuracy
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

import cmg_gym  # noqa: F401


def run(actions: np.ndarray, substeps: int) -> tuple[np.ndarray, float]:
    env = gym.make("CMGSlew-v0", substeps=substeps).unwrapped
    env.reset(seed=0)
    drift = 0.0
    for a in actions:
        *_, info = env.step(a)
        drift = max(drift, float(np.linalg.norm(info["total_momentum_inertial"])) / 542.32)
    return info["quaternion"].copy(), drift


def main() -> None:
    rng = np.random.default_rng(0)
    print(f"{'rates (rad/s)':>14} {'substeps':>8} {'momentum drift/h':>17} {'quaternion err':>15}")
    for amp in (0.02, 0.2, 1.0):
        actions = rng.uniform(-amp, amp, size=(300, 4))
        ref, _ = run(actions, 256)
        for substeps in (2, 8):
            q, drift = run(actions, substeps)
            print(
                f"{'+-' + format(2 * amp, 'g'):>14} {substeps:>8} {drift:>17.1e} {np.abs(q - ref).max():>15.1e}"
            )


if __name__ == "__main__":
    main()

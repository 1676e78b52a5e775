"""Print docs/validation.md's integration-accuracy table: RK4 error of CMGSlew-v0 over 150 s of
random gimbal rates, against a 256-substep reference run from the same start; then the
same for the extended kernel (mounting misalignment; gimbal inertia with a rate loop, with
and without a saturating motor: the gimbal angles and rates then integrated too).

    .venv/bin/python -m validation.accuracy
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

import cmg_gym  # noqa: F401

EXTENDED: dict[str, dict[str, Any]] = {
    "misalignment 1 deg": {"model_uncertainty": {"misalignment_deg": 1.0}},
    "gimbal 0.5 kg m^2, loop 4 rad/s": {
        "actuator": {"gimbal_inertia": 0.5, "rate_loop_bandwidth": 4.0}
    },
    "gimbal 0.5 kg m^2, loop 4 rad/s, 15 N m": {
        "actuator": {"gimbal_inertia": 0.5, "rate_loop_bandwidth": 4.0, "max_gimbal_torque": 15.0}
    },
}
"""The extended configurations measured (names as printed), all at the env's default dt."""


def run(actions: np.ndarray, substeps: int, **kwargs: Any) -> tuple[np.ndarray, float]:
    """Final quaternion and the largest total-momentum drift / h (the paper's start has
    zero total momentum) of ``actions`` at ``substeps``."""
    env = gym.make("CMGSlew-v0", substeps=substeps, **kwargs).unwrapped
    _, info = env.reset(seed=0)
    h0 = info["total_momentum_inertial"].copy()
    drift = 0.0
    for a in actions:
        *_, info = env.step(a)
        drift = max(drift, float(np.linalg.norm(info["total_momentum_inertial"] - h0)) / 542.32)
    return info["quaternion"].copy(), drift


def table(label: str, **kwargs: Any) -> None:
    """One table: rates of three sizes at 2 and 8 substeps against 256."""
    rng = np.random.default_rng(0)
    print(label)
    print(f"{'rates (rad/s)':>14} {'substeps':>8} {'momentum drift/h':>17} {'quaternion err':>15}")
    for amp in (0.02, 0.2, 1.0):
        actions = rng.uniform(-amp, amp, size=(300, 4))
        ref, _ = run(actions, 256, **kwargs)
        for substeps in (2, 8):
            q, drift = run(actions, substeps, **kwargs)
            err = np.abs(q - ref).max()
            print(f"{'+-' + format(2 * amp, 'g'):>14} {substeps:>8} {drift:>17.1e} {err:>15.1e}")


def main() -> None:
    table("CMGSlew-v0")
    for label, kwargs in EXTENDED.items():
        table(f"CMGSlew-v0, {label}", **kwargs)


if __name__ == "__main__":
    main()

"""Could a CMGSteering-v0 agent learn its margin from the reference's null motion?

CMGSteering-v0's agent sets only the null motion; the torque is the Eq. (18) regulator's.
This replays the reference's null motion as that action (no learning): at each step the
reference's gimbal rates (plan + Eq. 18 tracking + Eq. 19, acting on the v1 part of the
observation) are projected on the null vector ``n_hat`` and the env's own Eq. (19) home
term is subtracted, ``a = (n_hat . sigma_dot_ref - base) / max_null_rate``. If the expert's
null motion were what keeps ``m`` high, this "expert" would show it, and a student could
learn it; the reference itself (CMGSlew-v1, same episodes) and action 0 are printed beside::

    .venv/bin/python experiments/steering_expert_probe.py --episodes 50 --seed 7000
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import baselines  # noqa: E402,F401  (registers CMGSteering-v0)
from baselines.evaluation import evaluate  # noqa: E402
from baselines.policies import make_policy  # noqa: E402
from baselines.steering_env import SteeringLaw  # noqa: E402
from cmg_gym.config import SlewConfigV1  # noqa: E402
from cmg_gym.layout import OBS_V1  # noqa: E402

KEYS = (
    "success_rate", "final_error_deg_p95", "min_singularity_measure_median",
    "min_singularity_measure_min", "final_gimbal_drift_deg_median", "gimbal_effort_rad2_per_s_mean",
)  # fmt: skip


class ReferenceNullMotion:
    """The reference's gimbal rates projected on ``n_hat``, as CMGSteering-v0's action."""

    name = "reference null motion, replayed"

    def __init__(self, config: SlewConfigV1, law: SteeringLaw) -> None:
        self.reference = make_policy("reference", config)
        self.law = law

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        v1 = np.asarray(obs, dtype=np.float32)[:, : OBS_V1.size]  # the steering obs starts so
        action, _ = self.reference.predict(v1, episode_start=episode_start, deterministic=True)
        rates = np.asarray(action, dtype=np.float64) * self.law.max_rate
        # the env's own command at this state: n_hat and its Eq. (19) home term
        command = self.law.command(v1)
        along = np.sum(command.null_vector * rates, axis=-1)
        a = (along - command.base) / self.law.max_null_rate
        return np.clip(a, -1.0, 1.0)[:, None].astype(np.float32), None


class ActionZero:
    """Action 0: the pinv law plus the env's Eq. (19) home term."""

    name = "action 0 (pinv + Eq. 19 home)"

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        return np.zeros((len(obs), 1), dtype=np.float32), None


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--seed", type=int, default=7000)
    args = p.parse_args(argv)
    law = gym.make("CMGSteering-v0").unwrapped.law  # the env's law, with its defaults
    config = law.config
    rows = []
    for policy, env_id in (
        (ReferenceNullMotion(config, law), "CMGSteering-v0"),
        (ActionZero(), "CMGSteering-v0"),
        (make_policy("reference", config), "CMGSlew-v1"),
    ):
        r = evaluate(policy, "random", args.episodes, args.seed, progress=False, env_id=env_id)
        rows.append((getattr(policy, "name", "reference"), env_id, r.aggregate))
    print(f"random slews, {args.episodes} episodes seeded {args.seed} + i")
    print(
        "| policy | env | success | p95 (deg) | min m median | worst | drift median (deg) | effort |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for name, env_id, g in rows:
        v = [g[k] for k in KEYS]
        print(
            f"| {name} | {env_id} | {v[0]:.0%} | {v[1]:.3g} | {v[2]:.3g} | {v[3]:.2g} | {v[4]:.3g} | {v[5]:.3g} |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""What a local null motion can buy on the paper's controller without its own: a hand law
as the correction of a ``"null"``-projected residual on ``reference_no_null``, scored on
the nominal targets beside the reference.

The law, in the agent's units before the projection and the residual ``scale``:
``a = clip(-k * wrap(sigma - sigma_0) + g * grad m(sigma), -1, 1)``, a pull of the gimbals
back to where the episode started (the drift targets) and a climb of the singularity
measure (the margin targets), both projected onto the null vector of the CMG Jacobian
(:func:`training.agents.residual.project`) so the base's torque is untouched. A local
law sees only the present gimbal angles: it is what learned null motion without the
plan could at best be expected to find::

    .venv/bin/python experiments/null_motion_ceiling.py --law 0.01,5,0 --law 0.025,5,20 \\
        --seed 6100000 --episodes 30
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from agent_targets import SCENARIOS, _fmt, row, targets  # noqa: E402


class LocalNullLaw:
    """The hand law above as a ``Policy`` (the residual's agent)."""

    def __init__(self, pyramid_angle: float, k: float, g: float) -> None:
        self.beta, self.k, self.g = pyramid_angle, k, g
        self.home: np.ndarray | None = None

    def predict(
        self, observation: np.ndarray, state: Any = None,
        episode_start: np.ndarray | None = None, deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:  # fmt: skip
        from cmg_gym import physics
        from cmg_gym.config import decode_observation

        sigma = decode_observation(observation)["gimbal_angles"]
        if self.home is None:
            self.home = sigma.copy()
        if episode_start is not None:
            starts = np.asarray(episode_start, dtype=bool)
            self.home[starts] = sigma[starts]
        drift = np.angle(np.exp(1j * (sigma - self.home)))
        grad = physics.singularity_gradient(sigma, self.beta)
        return np.clip(-self.k * drift + self.g * grad, -1.0, 1.0), state


def _law(text: str) -> tuple[float, float, float]:
    try:
        scale, k, g = (float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected SCALE,K,G (numbers), got {text!r}") from None
    return scale, k, g


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--law", type=_law, action="append", required=True, metavar="SCALE,K,G")
    p.add_argument("--seed", type=int, default=6100000)
    p.add_argument("--episodes", type=int, default=30)
    args = p.parse_args(argv)

    from baselines.evaluation import evaluate
    from baselines.policies import make_policy
    from training.agents.loading import acting_env
    from training.agents.residual import ResidualPolicy

    def score(policy: Any, scenario: str) -> dict[str, float]:
        return row(evaluate(policy, scenario, args.episodes, args.seed, env_id="CMGSlew-v1",
                            progress=False))  # fmt: skip

    for scenario in SCENARIOS:
        config = acting_env("CMGSlew-v1", {"scenario": scenario}).config
        ref = score(make_policy("reference", config), scenario)
        print(f"reference {scenario}: {_fmt(ref)}")
        base = score(make_policy("reference_no_null", config), scenario)
        missed = [t for t, ok in targets(scenario, base, ref).items() if not ok]
        print(f"reference_no_null {scenario}: {_fmt(base)}  missed: {missed or 'none'}")
        for scale, k, g in args.law:
            law = LocalNullLaw(config.cluster.pyramid_angle, k, g)
            policy = ResidualPolicy(make_policy("reference_no_null", config), law, scale,
                                    "null", config.cluster)  # fmt: skip
            r = score(policy, scenario)
            missed = [t for t, ok in targets(scenario, r, ref).items() if not ok]
            print(f"law scale {scale:g} k {k:g} g {g:g} {scenario}: {_fmt(r)}  "
                  f"missed: {missed or 'none'}", flush=True)  # fmt: skip
    return 0


if __name__ == "__main__":
    np.seterr(all="ignore")
    raise SystemExit(main())

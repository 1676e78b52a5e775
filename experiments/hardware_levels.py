"""Do mounting misalignment or a torque-limited gimbal motor break the classical laws?

A quick measurement, not a benchmark family (docs/tasks.md quotes it): the model-uncertainty
family's task (the paper's slew from a yaw offset of up to 20 deg, controllers with the
nominal model) with each CMG tilted by up to ``d`` deg, or with gimbals of 0.5 kg m^2 and
a motor limited to ``u`` N m, and a few classical policies on a few episodes each.

    PYTHONPATH=. .venv/bin/python experiments/hardware_levels.py [--episodes 8] [--json PATH]
"""

from __future__ import annotations

import argparse
import dataclasses
from typing import Any

from baselines.evaluation import evaluate
from baselines.families import FAMILIES, classical_policy

POLICIES = ("reference", "gsr", "sr", "pinv")
LEVELS: dict[str, dict[str, Any]] = {
    "nominal": {},
    "misalignment 0.5 deg": {"model_uncertainty": {"misalignment_deg": 0.5}},
    "misalignment 1 deg": {"model_uncertainty": {"misalignment_deg": 1.0}},
    "misalignment 2 deg": {"model_uncertainty": {"misalignment_deg": 2.0}},
    "misalignment 5 deg": {"model_uncertainty": {"misalignment_deg": 5.0}},
    "gimbal 0.5 kg m^2, 30 N m": {"actuator": {"gimbal_inertia": 0.5, "max_gimbal_torque": 30.0}},
    "gimbal 0.5 kg m^2, 10 N m": {"actuator": {"gimbal_inertia": 0.5, "max_gimbal_torque": 10.0}},
    "gimbal 0.5 kg m^2, 5 N m": {"actuator": {"gimbal_inertia": 0.5, "max_gimbal_torque": 5.0}},
    "gimbal 0.5 kg m^2, 2 N m": {"actuator": {"gimbal_inertia": 0.5, "max_gimbal_torque": 2.0}},
}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--episodes", type=int, default=8)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", metavar="PATH")
    args = parser.parse_args(argv)
    base = FAMILIES["model_uncertainty"]
    rows = []
    print(
        f"{'level':28s} {'policy':10s} {'success':>8s} {'final err p50 (deg)':>19s} {'min m':>7s}"
    )
    for label, kwargs in LEVELS.items():
        family = dataclasses.replace(base, env_kwargs=lambda d, kwargs=kwargs: kwargs)
        for name in POLICIES:
            policy = classical_policy(name, family, 1.0)
            result = evaluate(policy, family.scenario, args.episodes, args.seed,
                              env_kwargs=family.kwargs(1.0), progress=False)  # fmt: skip
            agg = result.aggregate
            row = {"level": label, "policy": name, **{k: agg[k] for k in agg
                   if isinstance(agg[k], (int, float, bool))}}  # fmt: skip
            rows.append(row)
            print(f"{label:28s} {name:10s} {agg.get('success_rate', float('nan')):8.2f} "
                  f"{agg.get('final_error_deg_median', float('nan')):19.3g} "
                  f"{agg.get('min_singularity_measure_min', float('nan')):7.3f}", flush=True)  # fmt: skip
    if args.json:
        from cmg_gym.io import write_json

        write_json(args.json, {"episodes": args.episodes, "seed": args.seed, "rows": rows})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

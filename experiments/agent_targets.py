"""The nominal agents' targets (the nominal targets of learning from the expert), every training
seed, beside the reference on the same episodes.

    python experiments/agent_targets.py AGENT_DIR [AGENT_DIR ...] [--seed S] [--episodes 50]

Each agent (a run directory or a shipped agent, all seeds of one config or several) is
evaluated in its own env id with its own env kwargs on random slews and on the paper's
slew from +-40 deg yaw offsets, episode i seeded ``S + i``; so is the reference (the
paper's controller, planning each random slew) on the same episodes. Printed: one row per
agent and scenario with the target figures, and which targets the row meets. ``--json``
writes every number. The seeds a target is checked on are yours to choose: tune on some,
report others.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

import numpy as np

from baselines.evaluation import evaluate
from baselines.policies import make_policy
from cmg_gym.io import write_json
from training.agents.loading import acting_env, load_policy, trained_env

SCENARIOS = ("random", "paper_yaw_offset")


def row(result: Any) -> dict[str, float]:
    """The target figures of one evaluation."""
    eps = result.episodes
    a = result.aggregate
    return {
        "success_rate": a["success_rate"],
        "final_error_deg_p95": a["final_error_deg_p95"],
        "final_body_rate_max": max(e["final_body_rate"] for e in eps),
        "min_singularity_measure_median": a["min_singularity_measure_median"],
        "min_singularity_measure_min": a["min_singularity_measure_min"],
        "final_gimbal_drift_deg_median": a["final_gimbal_drift_deg_median"],
        "final_gimbal_drift_deg_max": a["final_gimbal_drift_deg_max"],
        "gimbal_effort_rad2_per_s_mean": a["gimbal_effort_rad2_per_s_mean"],
    }


def targets(scenario: str, r: dict[str, float], ref: dict[str, float]) -> dict[str, bool]:
    """Which of the nominal agent's targets a row meets (the reference's row beside it)."""
    if scenario == "random":
        return {
            "success >= 99%": r["success_rate"] >= 0.99,
            "p95 <= 0.01 deg": r["final_error_deg_p95"] <= 0.01,
            "|w| max <= 1e-4": r["final_body_rate_max"] <= 1e-4,
            "median min m >= 0.6": r["min_singularity_measure_median"] >= 0.6,
            "worst min m >= 0.05": r["min_singularity_measure_min"] >= 0.05,
            "drift median <= 1 deg": r["final_gimbal_drift_deg_median"] <= 1.0,
            "drift max <= 5 deg": r["final_gimbal_drift_deg_max"] <= 5.0,
            "effort <= 2x ref": r["gimbal_effort_rad2_per_s_mean"]
            <= 2.0 * ref["gimbal_effort_rad2_per_s_mean"],
        }
    return {
        "success 100%": r["success_rate"] >= 1.0,
        "p95 <= 0.01 deg": r["final_error_deg_p95"] <= 0.01,
        "min m >= 0.9x ref": r["min_singularity_measure_min"]
        >= 0.9 * ref["min_singularity_measure_min"],
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("agents", nargs="+", type=Path)
    p.add_argument("--seed", type=int, default=424242)
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    out: dict[str, Any] = {"seed": args.seed, "episodes": args.episodes, "rows": []}
    refs: dict[tuple[str, str], dict[str, float]] = {}
    for agent in args.agents:
        recorded = trained_env(agent)
        if recorded is None:
            raise SystemExit(f"{agent}: records no training env")
        env_id, kwargs = recorded
        kw = {k: v for k, v in kwargs.items() if k != "scenario"}
        for scenario in SCENARIOS:
            config = acting_env(env_id, {**kw, "scenario": scenario}).config
            key = (env_id, scenario)
            if key not in refs:
                # the reference acts in CMGSlew-v1's observation (its first 18 entries: v0's)
                ref_env = "CMGSlew-v1" if env_id == "CMGSteering-v0" else env_id
                ref_cfg = acting_env(ref_env, {"scenario": scenario}).config
                res = evaluate(make_policy("reference", ref_cfg), scenario, args.episodes,
                               args.seed, env_id=ref_env, progress=False)  # fmt: skip
                refs[key] = row(res)
                out["rows"].append({"policy": "reference", "scenario": scenario, **refs[key]})
                print(f"reference {scenario}: " + _fmt(refs[key]))
            res = evaluate(load_policy(agent, config, env_id=env_id), scenario, args.episodes,
                           args.seed, env_kwargs=kw, env_id=env_id, progress=False)  # fmt: skip
            r = row(res)
            met = targets(scenario, r, refs[key])
            out["rows"].append({"policy": str(agent), "scenario": scenario, **r, "targets": met})
            missed = [k for k, v in met.items() if not v]
            print(f"{agent} {scenario}: " + _fmt(r) + (f"  missed: {'; '.join(missed)}"
                                                       if missed else "  all targets met"))  # fmt: skip
    if args.json:
        write_json(args.json, out)
    return 0


def _fmt(r: dict[str, float]) -> str:
    def g(v: float) -> str:
        return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.3g}"

    return (
        f"success {r['success_rate']:.0%}, p95 {g(r['final_error_deg_p95'])} deg, |w| max "
        f"{g(r['final_body_rate_max'])}, min m median {g(r['min_singularity_measure_median'])} "
        f"worst {g(r['min_singularity_measure_min'])}, drift median "
        f"{g(r['final_gimbal_drift_deg_median'])} max {g(r['final_gimbal_drift_deg_max'])} deg, "
        f"effort {g(r['gimbal_effort_rad2_per_s_mean'])}"
    )


if __name__ == "__main__":
    np.seterr(all="ignore")
    raise SystemExit(main())

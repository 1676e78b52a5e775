"""``cmg-gym optimize`` and ``cmg-gym reproduce``: the paper's method from the command line."""

from __future__ import annotations

import argparse
import math
import sys
from typing import Any

import numpy as np

from cmg_gym.io import write_json


def register_optimize(subparsers: Any) -> None:
    """Add ``optimize``: solve the open-loop problem of Eqs. (5)-(8)."""
    p = subparsers.add_parser(
        "optimize",
        help="solve the open-loop gimbal-rate problem (Eqs. 5-8) by multi-start SLSQP",
        description=(
            "Plan a rest-to-rest slew: polynomial gimbal rates (Eq. 6) maximizing the "
            "smallest singularity measure (Eq. 8), attitude from kinematics only (Eq. 5)."
        ),
    )
    p.add_argument("--maneuver", choices=["paper"], default="paper", help="the slew to plan")
    p.add_argument(
        "--yaw-offset-deg", type=float, default=0.0, help="initial yaw offset added (deg)"
    )
    p.add_argument("--degree", type=int, default=4, help="highest power of tau in Eq. (6)")
    p.add_argument("--steps", type=int, default=200, help="RK4 steps (and grid of Eq. 8)")
    p.add_argument("--starts", type=int, default=None, help="random starts (default 32)")
    p.add_argument("--seed", type=int, default=0, help="seed of the starts")
    p.add_argument("--no-return", action="store_true", help="do not require sigma(T) = sigma(0)")
    p.add_argument(
        "--rate-limit", type=float, default=None, help="gimbal-rate inequality limit (rad/s)"
    )
    p.add_argument(
        "--final-time-bounds",
        type=float,
        nargs=2,
        metavar=("LOW_S", "HIGH_S"),
        default=None,
        help="make the final time a free parameter in these bounds (s)",
    )
    p.add_argument(
        "--min-measure",
        type=float,
        default=None,
        help="with --final-time-bounds: minimum time subject to m >= this",
    )
    p.add_argument("--json", metavar="PATH", help="write the summary as JSON")
    p.add_argument("--save", metavar="PATH", help="write the solution file (JSON)")
    t = p.add_argument_group(
        "minimum time (baselines.min_time, needs the optimal extra)",
        "the least-time rest-to-rest slew with the full dynamics (Eqs. 12, 14), gimbal "
        "rates piecewise constant on N intervals, m >= --m-min; replayed in the env",
    )
    t.add_argument("--min-time", action="store_true", help="plan the minimum-time slew")
    t.add_argument("--m-min", type=float, default=0.0, help="path constraint m >= this (default 0)")
    t.add_argument(
        "--fixed-gimbal-end",
        action="store_true",
        help="end with the gimbals at their initial angles (default: free end angles)",
    )
    t.add_argument(
        "--maneuver-time",
        type=float,
        default=None,
        metavar="T_S",
        help="instead of the least time, the plan of T_S s with the best margin (max min m)",
    )
    t.add_argument("--intervals", type=int, default=100, help="control intervals N")
    t.add_argument("--substeps", type=int, default=2, help="RK4 steps per interval")
    t.add_argument(
        "--max-gimbal-acceleration",
        type=float,
        default=None,
        help="gimbal acceleration limit (rad/s^2), as the env's actuator applies it",
    )
    t.add_argument(
        "--env-id", default="CMGSlew-v1", help="env the plan is replayed in (CMGSlew-v0/v1)"
    )
    p.set_defaults(func=_optimize)


def _optimize(args: argparse.Namespace) -> int:
    if args.min_time:
        try:
            return _optimize_min_time(args)
        except ImportError as exc:
            # casadi is an optional extra; cmg_gym.cli's hints know only its own extras
            print(f"cmg-gym: {exc}", file=sys.stderr)
            return 2
    from baselines.open_loop import PAPER_STARTS, OpenLoopProblem, optimize
    from cmg_gym.params import Maneuver

    problem = OpenLoopProblem.from_maneuver(
        Maneuver.paper(yaw_offset=math.radians(args.yaw_offset_deg)),
        degree=args.degree,
        steps=args.steps,
        return_gimbals=not args.no_return,
        rate_limit=args.rate_limit,
        final_time_bounds=None if args.final_time_bounds is None else tuple(args.final_time_bounds),
        min_measure=args.min_measure,
    )
    starts = PAPER_STARTS if args.starts is None else args.starts
    sol = optimize(problem, starts=starts, seed=args.seed, progress=True)
    summary = solution_summary(sol)
    d = sol.diagnostics
    print(
        f"maneuver: {args.maneuver} (yaw offset {args.yaw_offset_deg:g} deg), degree {args.degree}"
    )
    print(f"  min singularity measure  {summary['min_singularity_measure']:.6f}")
    print(f"  max gimbal rate          {summary['max_gimbal_rate_deg_per_s']:.4f} deg/s")
    print(f"  final time               {summary['final_time_s']:.3f} s")
    print(
        "  final gimbal angles      "
        + ", ".join(f"{a:.4f}" for a in summary["final_gimbal_angles_deg"])
        + " deg"
    )
    for name, value in summary["constraint_residuals"].items():
        print(f"  residual {name:<22s} {value:.3g}")
    print(
        f"  starts {d['starts']} (seed {d['seed']}): {d['feasible_starts']} feasible, "
        f"{d['starts_at_best']} within {d['best_tolerance']:g} of the best"
    )
    print(f"  wall time                {summary['wall_time_s']:.2f} s")
    if args.save:
        print(f"solution written to {sol.save(args.save)}")
    if args.json:
        write_json(args.json, summary)
    return 0


def _optimize_min_time(args: argparse.Namespace) -> int:
    from baselines.min_time import MinTimeProblem, max_margin, min_time, replay

    if args.env_id not in ("CMGSlew-v0", "CMGSlew-v1"):
        raise ValueError(f"--env-id: expected CMGSlew-v0 or CMGSlew-v1, got {args.env_id!r}")
    for flag, value in (
        ("--final-time-bounds", args.final_time_bounds),
        ("--min-measure", args.min_measure),
        ("--rate-limit", args.rate_limit),
    ):
        if value is not None:
            raise ValueError(f"{flag}: not used with --min-time (see --m-min, --maneuver-time)")
    problem = MinTimeProblem.paper(
        yaw_offset=math.radians(args.yaw_offset_deg),
        min_measure=args.m_min,
        final_gimbal_angles=np.zeros(4) if args.fixed_gimbal_end else None,
        max_gimbal_acceleration=args.max_gimbal_acceleration,
        intervals=args.intervals,
        substeps=args.substeps,
    )
    if args.maneuver_time is not None:
        sol = max_margin(problem, args.maneuver_time)
    else:
        sol = min_time(problem)
    summary = sol.summary()
    summary["yaw_offset_deg"] = args.yaw_offset_deg
    summary["replay"] = replay(sol, args.env_id)
    r = summary["replay"]
    what = "best margin in the given time" if args.maneuver_time is not None else "minimum time"
    print(
        f"maneuver: {args.maneuver} (yaw offset {args.yaw_offset_deg:g} deg), {what}, "
        f"m >= {args.m_min:g}, gimbal end {'fixed' if args.fixed_gimbal_end else 'free'}"
    )
    print(f"  final time               {summary['final_time_s']:.3f} s")
    print(
        f"  grid                     {summary['intervals']} intervals of "
        f"{summary['dt_s']:.4f} s, {summary['substeps']} RK4 substeps"
    )
    print(f"  min singularity measure  {summary['min_singularity_measure']:.6f}")
    print(f"  max gimbal rate          {summary['max_gimbal_rate_deg_per_s']:.4f} deg/s")
    print(
        "  final gimbal angles      "
        + ", ".join(f"{a:.4f}" for a in summary["final_gimbal_angles_deg"])
        + " deg"
    )
    print(
        f"  replayed in {r['env_id']}     error {r['attitude_error_deg']:.3g} deg, "
        f"body rate {r['body_rate']:.3g} rad/s"
    )
    print(
        f"  IPOPT                    {summary['status']}, {summary['iterations']} iterations, "
        f"{summary['wall_time_s']:.2f} s wall, {summary['cpu_time_s']:.2f} s CPU"
    )
    if args.save:
        print(f"solution written to {sol.save(args.save)}")
    if args.json:
        write_json(args.json, summary)
    return 0 if summary["success"] else 1


def solution_summary(sol: Any) -> dict[str, Any]:
    """Headline numbers of an :class:`~baselines.open_loop.OpenLoopSolution`."""
    d = sol.diagnostics
    return {
        "min_singularity_measure": sol.min_singularity_measure(),
        "grid_min_singularity_measure": d.get("grid_min_singularity_measure"),
        "max_gimbal_rate_deg_per_s": math.degrees(sol.max_gimbal_rate()),
        "final_time_s": sol.final_time,
        "final_gimbal_angles_deg": np.degrees(sol.gimbal_angles(sol.final_time)).tolist(),
        "constraint_residuals": sol.boundary_residuals(),
        "starts": d.get("starts"),
        "feasible_starts": d.get("feasible_starts"),
        "starts_at_best": d.get("starts_at_best"),
        "iterations": d.get("iterations"),
        "success": d.get("success"),
        "wall_time_s": d.get("wall_time_s"),
    }


def register_reproduce(subparsers: Any) -> None:
    """Add ``reproduce``: the paper's Figures 1-12, the yaw-offset sweep and a JSON."""
    p = subparsers.add_parser(
        "reproduce",
        help="reproduce Vadali & Krishnan (1995): Figures 1-12, yaw-offset sweep",
        description=(
            "Open-loop plan of the paper's slew (Figs. 1-5), closed loop from a 20 deg yaw "
            "offset without and with null motion (Figs. 6-12), and the largest yaw offset "
            "that stays clear of singularity."
        ),
    )
    p.add_argument("--out", default="reproduction", help="directory for the figures")
    p.add_argument("--json", metavar="PATH", help="write the headline numbers as JSON")
    p.add_argument("--dt", type=float, default=0.1, help="env control interval (s)")
    p.add_argument(
        "--sweep-step-deg", type=float, default=1.0, help="yaw step of the +-60 deg sweep"
    )
    p.add_argument(
        "--local-optima-starts",
        type=int,
        default=24,
        help="optimizer starts searched for other local optima to sweep (0: skip)",
    )
    p.add_argument(
        "--docs",
        metavar="DIR",
        help="also copy the figures docs/paper.md shows to DIR (as paper_<name>.png)",
    )
    p.add_argument(
        "--solve",
        action="store_true",
        help="re-solve the open-loop problem instead of loading the shipped solution",
    )
    p.set_defaults(func=_reproduce)


def _reproduce(args: argparse.Namespace) -> int:
    from baselines.reproduce import copy_key_figures, print_summary, reproduce

    if not 0 < args.sweep_step_deg <= 60:
        raise ValueError(f"--sweep-step-deg: must lie in (0, 60], got {args.sweep_step_deg}")
    if args.local_optima_starts < 0:
        raise ValueError(f"--local-optima-starts: must be >= 0, got {args.local_optima_starts}")
    side = np.arange(0.0, 60.0 + 1e-9, args.sweep_step_deg)
    offsets = np.unique(np.concatenate([-side, side]))
    results = reproduce(
        args.out,
        dt=args.dt,
        solve=args.solve,
        progress=True,
        sweep_offsets_deg=offsets,
        local_optima_starts=args.local_optima_starts,
    )
    print_summary(results)
    if args.docs:
        copy_key_figures(args.out, args.docs)
    if args.json:
        write_json(args.json, results)
    return 0

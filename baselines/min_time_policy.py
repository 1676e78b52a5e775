"""``MinTimePolicy``: the paper's tracking controller on a plan of the physical limit.

For a maneuver time T the policy tracks the plan of :func:`baselines.min_time.max_margin`
(the full dynamics, Eqs. 12 and 14; piecewise-constant gimbal rates) by the Eq. (18)
law with the Eq. (19) null motion toward the plan's gimbal angles, exactly as
:class:`baselines.reference.ReferencePolicy` tracks the paper's polynomial plan (it
is that class, given this plan).

Which plan "the minimum-time plan for a maneuver time" is: the one that finishes in
T with the largest smallest singularity measure ``m*(T)``. It is also the
minimum-time plan for the margin ``m*(T)`` (the least time is increasing in the
margin, so the least time at ``m*(T)`` is T), so the two readings meet on the
frontier; but the max-margin plan is defined for every feasible T, while a
minimum-time plan for an arbitrary margin would finish early and rest, and it leaves
the tracking law the most torque authority for its corrections (m far from 0). If
T is below the least time at any margin, no plan exists and construction raises.

Measured on ``agile`` (CMGSlew-v1, the shipped plans, one episode each, 2026-12-20):
success at T = 150, 100, 75 and 60 s (final error 0.010, 0.046, 0.15, 0.54 deg; the
smallest m along the closed loop 0.81, 0.67, 0.40, 0.10 against the plans' 0.81,
0.68, 0.58, 0.57); at 50 s it fails by a hair, 0.46 deg off but still turning at
1.02e-3 rad/s (the tolerance is 1e-3), min m 0.044: the plan (margin 0.57) exists
and replays open loop to 1e-10 deg, but Eq. (18)'s corrections at gimbal rates near
the 2 rad/s limit are clipped and spend the margin. With ``hold_midpoint=False`` the
60 and 50 s levels fail (1.06 and 2.07 deg).
"""

from __future__ import annotations

import functools
import math
from typing import Any

from baselines.min_time import (
    PLANS_DIR,
    MinTimeProblem,
    MinTimeSolution,
    max_margin_by_continuation,
    plan_file_name,
)
from baselines.reference import PAPER_SCENARIOS, ReferencePolicy
from cmg_gym.config import SlewConfig
from cmg_gym.params import CMGCluster, Spacecraft, real_number


def _shipped(problem: MinTimeProblem, maneuver_time: float) -> MinTimeSolution | None:
    """The plan ``python -m baselines.min_time limits --plans`` saved for this level, if
    it was solved for this very problem (model, grid, margin checks)."""
    path = PLANS_DIR / plan_file_name(maneuver_time)
    if not path.exists():
        return None
    plan = MinTimeSolution.load(path)
    if plan.problem.to_dict() != problem.to_dict() or plan.final_time != maneuver_time:
        return None
    return plan


@functools.lru_cache(maxsize=16)
def _plan(
    maneuver_time: float, spacecraft: Spacecraft, cluster: CMGCluster, intervals: int
) -> MinTimeSolution:
    problem = MinTimeProblem.paper(spacecraft=spacecraft, cluster=cluster, intervals=intervals)
    shipped = _shipped(problem, maneuver_time)
    if shipped is not None:
        return shipped
    plan = max_margin_by_continuation(problem, maneuver_time)
    if not plan.diagnostics["success"]:
        raise RuntimeError(
            f"MinTimePolicy: no plan of the paper's slew in {maneuver_time:g} s converged "
            f"({plan.diagnostics['status']}); below the least time "
            "(python -m baselines.min_time limits) none exists"
        )
    return plan


def min_time_plan(
    maneuver_time: float,
    spacecraft: Spacecraft | None = None,
    cluster: CMGCluster | None = None,
    intervals: int = 100,
) -> MinTimeSolution:
    """The max-margin plan of the paper's slew in ``maneuver_time`` s (cached per model):
    the shipped one (``baselines/data/min_time_plans/``) when it was solved for this
    model and grid, else solved now (the least-time plan, then the plan of T from it;
    a few minutes on one core)."""
    t = real_number(maneuver_time, "maneuver_time")
    if not t > 0:
        raise ValueError(f"maneuver_time: must be > 0 s, got {maneuver_time!r}")
    return _plan(t, spacecraft or Spacecraft(), cluster or CMGCluster(), intervals)


class MinTimePolicy(ReferencePolicy):
    """The Eq. (18) tracking law with Eq. (19) null motion about the max-margin plan of a
    maneuver time (module docstring). Build it with :meth:`for_maneuver_time`."""

    @classmethod
    def for_maneuver_time(
        cls,
        config: SlewConfig,
        maneuver_time: float,
        solution: MinTimeSolution | None = None,
        intervals: int = 100,
        **kwargs: Any,
    ) -> MinTimePolicy:
        """The policy for envs built with ``config`` (the paper's slew, as on ``agile``)
        to finish in ``maneuver_time`` s; ``solution`` overrides the plan (e.g. a loaded
        one). ``kwargs`` go to :class:`ReferencePolicy` (gains, ``hold_midpoint``)."""
        if config.scenario not in PAPER_SCENARIOS:
            raise ValueError(
                f"config: MinTimePolicy plans the paper's slew (scenarios {PAPER_SCENARIOS}), "
                f"got scenario {config.scenario!r}"
            )
        t = real_number(maneuver_time, "maneuver_time")
        if not t > 0:
            raise ValueError(f"maneuver_time: must be > 0 s, got {maneuver_time!r}")
        if solution is None:
            solution = min_time_plan(t, config.spacecraft, config.cluster, intervals)
        elif not math.isclose(solution.final_time, t, rel_tol=1e-9):
            raise ValueError(
                f"solution: planned for {solution.final_time:g} s, not maneuver_time = {t:g} s"
            )
        return cls(
            config.spacecraft,
            config.cluster,
            config.dt,
            config.horizon,
            solution=solution,  # type: ignore[arg-type]  (the plan interface ReferencePolicy reads)
            null_motion=True,
            maneuver_time=t,
            **kwargs,
        )

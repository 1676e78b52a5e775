"""Task families of the steering benchmark: where classical steering breaks.

Each :class:`Family` is a documented, seeded task with one difficulty parameter: the
env keyword arguments (task features of :mod:`cmg_gym.tasks`, horizon) and reset
options of each difficulty level, on one base scenario. ``cmg-gym benchmark``
(:mod:`training.evaluation.benchmark`) sweeps every policy over every family's levels. Level 0
of each family is the nominal task.

The families, and the fair classical opponents built for each
(:func:`classical_policy`): the paper's reference controller (tracking its
open-loop plan, Eq. 18 and Eq. 19); the reference re-planning from the measured
state where the helper exists; the Eq. (18) regulator with each steering law of
:mod:`baselines.steering`; and ``gsr_tuned``, the GSR-steered regulator with the gains
a GNC engineer would choose for the family (documented per family in
:data:`TUNED_GAINS`). The paper's gains stay the default everywhere else, ``gsr_tuned``
outside a family included (it is then ``gsr``). The policies are those of
:mod:`baselines.registry`; ``cmg-gym evaluate --policy NAME --family F --level I`` runs
one benchmark cell (the level's env, its reset options and this policy build).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from baselines.evaluation import yaw_offset_options
from baselines.policy import Policy
from baselines.registry import build_policy, policy_names
from cmg_gym.config import SlewConfig, make_config


@dataclass(frozen=True)
class Family:
    """One task family: a name, what it varies, its levels and what each level sets."""

    name: str
    description: str
    parameter: str
    """What the difficulty is, with its unit (the plots' x axis)."""
    levels: tuple[float, ...]
    """Difficulty values, easiest (nominal) first."""
    scenario: str
    env_kwargs: Callable[[float], dict[str, Any]]
    """Level -> CMGSlew keyword arguments (on top of ``base_kwargs``)."""
    base_kwargs: dict[str, Any] = field(default_factory=dict)
    options: Callable[[float, int], list[dict[str, Any]] | None] | None = None
    """(level, episodes) -> per-episode reset options, or None."""
    quick_levels: tuple[float, ...] = ()

    def kwargs(self, level: float) -> dict[str, Any]:
        """The env keyword arguments of ``level``."""
        return {**self.base_kwargs, **self.env_kwargs(level)}

    def config(self, level: float, env_id: str = "CMGSlew-v0") -> SlewConfig:
        """The env config of ``level`` (what a classical policy is built from: the
        nominal model, whatever the task features draw)."""
        from cmg_gym.config import SlewConfigV1

        cls = SlewConfigV1 if env_id == "CMGSlew-v1" else SlewConfig
        return make_config(cls, {"scenario": self.scenario, **self.kwargs(level)})


def _uncertainty(d: float) -> dict[str, Any]:
    if d == 0:
        return {}
    return {
        "model_uncertainty": {"inertia": d, "wheel_momentum": d / 4, "pyramid_angle_deg": 10 * d}
    }


def _sensing(d: float) -> dict[str, Any]:
    if d == 0:
        return {}
    return {
        "sensing": {
            "attitude_noise_deg": 0.1 * d,
            "attitude_bias_deg": d,
            "rate_noise": 1e-4 * d,
            "rate_bias": 2e-5 * d,
        }
    }


def _disturbance(d: float) -> dict[str, Any]:
    return (
        {} if d == 0 else {"disturbance": {"constant_torque": d, "gravity_gradient_rate": 0.0011}}
    )


def _actuator(d: float) -> dict[str, Any]:
    if d == 0:
        return {}
    return {
        "actuator": {"lag_time_constant": d, "max_gimbal_acceleration": 0.5, "rate_noise": 0.002}
    }


def _fault(d: float) -> dict[str, Any]:
    # d: how long before the end of the 150 s maneuver a gimbal sticks (0: no fault)
    if d == 0:
        return {}
    t = 150.0 - d
    return {"fault": {"probability": 1.0, "time_min": t, "time_max": t}}


#: The gimbal_motor family's gimbals: inertia about the gimbal axis (kg m^2) and the rate
#: loop's bandwidth (rad/s), the values the hardware measurement used (docs/tasks.md).
GIMBAL_MOTOR = {"gimbal_inertia": 0.5, "rate_loop_bandwidth": 4.0}


def _gimbal_motor(u: float) -> dict[str, Any]:
    # u: the motor's torque limit (N m); 0: the ideal rate servo of the nominal env
    return {} if u == 0 else {"actuator": {**GIMBAL_MOTOR, "max_gimbal_torque": u}}


def _agile(t: float) -> dict[str, Any]:
    return {"horizon": t + 50.0}


def _yaw_options(d: float, episodes: int) -> list[dict[str, Any]]:
    signs = np.where(np.arange(episodes) % 2 == 0, 1.0, -1.0)
    return yaw_offset_options(np.radians(d * signs))


FAMILIES: dict[str, Family] = {
    f.name: f
    for f in (
        Family(
            "model_uncertainty",
            "the true inertia (each principal moment +-d), wheel momentum (+-d/4) and pyramid "
            "angle (+-10 d deg) drawn per episode; controllers know the nominal model",
            "inertia error bound d",
            (0.0, 0.1, 0.25, 0.5, 0.75),
            "paper_yaw_offset",
            _uncertainty,
            {"max_yaw_offset_deg": 20.0},
            quick_levels=(0.0, 0.5),
        ),
        Family(
            "sensing",
            "attitude bias d deg and noise 0.1 d deg, rate bias 2e-5 d and noise 1e-4 d rad/s "
            "(1 sigma per axis) in the observation; a bias is not observable, so it stays in "
            "the final error: levels stop at the 1 deg tolerance",
            "attitude bias d (deg)",
            (0.0, 0.25, 0.5, 0.75, 1.0),
            "paper_yaw_offset",
            _sensing,
            {"max_yaw_offset_deg": 20.0},
            quick_levels=(0.0, 0.75),
        ),
        Family(
            "disturbance",
            "a constant body torque of d N m (random direction) plus LEO gravity gradient "
            "(n = 0.0011 rad/s, random nadir); no momentum dumping, so 5 N m over 200 s "
            "(1.8 h) approaches what the cluster can store",
            "constant torque d (N m)",
            (0.0, 1.0, 2.0, 3.0, 5.0),
            "paper_yaw_offset",
            _disturbance,
            {"max_yaw_offset_deg": 20.0},
            quick_levels=(0.0, 3.0),
        ),
        Family(
            "actuator",
            "gimbal-rate servo lag of time constant d s, acceleration limit 0.5 rad/s^2 and "
            "rate noise 0.002 rad/s",
            "lag time constant d (s)",
            (0.0, 0.5, 1.0, 2.0, 4.0),
            "paper_yaw_offset",
            _actuator,
            {"max_yaw_offset_deg": 20.0},
            quick_levels=(0.0, 2.0),
        ),
        Family(
            "gimbal_motor",
            "each gimbal has 0.5 kg m^2 about its axis and a rate-loop motor (4 rad/s) whose "
            "torque is limited to u N m; the motor also carries the gyroscopic load the body "
            "rate puts on its gimbal, so a weak motor lets the gimbal rates fall behind the "
            "commands (level 0: the ideal rate servo, no gimbal dynamics; mounting "
            "misalignment up to 5 deg broke no classical policy, so it has no family)",
            "motor torque limit u (N m; 0: ideal rate servo)",
            (0.0, 30.0, 10.0, 5.0, 2.0),
            "paper_yaw_offset",
            _gimbal_motor,
            {"max_yaw_offset_deg": 20.0},
            quick_levels=(0.0, 5.0),
        ),
        Family(
            "fault",
            "one gimbal (drawn per episode) sticks d s before the end of the 150 s maneuver "
            "and stays to the end: three CMGs, no null space",
            "fault lead d (s before 150 s)",
            (0.0, 30.0, 75.0, 120.0, 150.0),
            "paper_yaw_offset",
            _fault,
            {"max_yaw_offset_deg": 20.0},
            quick_levels=(0.0, 120.0),
        ),
        Family(
            "agile",
            "the paper's 150 deg slew in T s (plus 50 s to settle), toward the momentum "
            "envelope (the cluster holds only 4 h sin(delta) = 1.04 h along the pyramid axis)",
            "maneuver time T (s)",
            (150.0, 100.0, 75.0, 60.0, 50.0),
            "paper",
            _agile,
            quick_levels=(150.0, 50.0),
        ),
        Family(
            "yaw_offset",
            "the paper's slew from an initial yaw offset of +-d deg (alternating signs) while "
            "the reference tracks the nominal plan (its singularity-free domain ends near "
            "+-44 deg)",
            "initial yaw offset d (deg)",
            (0.0, 45.0, 60.0, 90.0, 120.0),
            "paper",
            lambda d: {},
            options=_yaw_options,
            quick_levels=(0.0, 90.0),
        ),
    )
}
"""Family name -> family; names are part of the benchmark's public output."""


TUNED_GAINS: dict[str, dict[str, Any]] = {
    # Stiffer attitude loop: an unknown inertia or an external torque is corrected 4x faster
    # (steady-state error tau_d / (k I) 4x smaller); k/k1 kept at 0.2 (the paper's ratio).
    "model_uncertainty": {"k": 0.08, "k1": 0.4},
    "disturbance": {"k": 0.08, "k1": 0.4},
    # Noise at these levels is far below what the 1 deg tolerance feels and a bias is not
    # observable to any gain: the paper's gains (softer ones, k = 0.005, missed the horizon).
    "sensing": {},
    # A slow servo adds phase lag: more rate damping (k1 doubled), the same stiffness.
    "actuator": {"k": 0.02, "k1": 0.2},
    # Three CMGs: a lower momentum budget keeps far from the reduced envelope.
    "fault": {"momentum_fraction": 0.25},
    # A lower momentum budget lowers the body rate and so the motors' gyroscopic load, but
    # measured on 8 episodes at 5 N m it did worse (0.25: 2/8, 0.15: 0/8, against the
    # paper's gains' 7/8; 0.15 does not finish in time): the paper's gains.
    "gimbal_motor": {},
    "yaw_offset": {},
}
"""Per family, the gains of ``gsr_tuned`` (:class:`baselines.policies.RegulatorPolicy`
arguments); ``agile`` scales the momentum budget with the maneuver time instead."""


def tuned_kwargs(family: str, level: float) -> dict[str, Any]:
    """``gsr_tuned``'s regulator arguments for a family level."""
    if family == "agile":
        if not level > 0:
            raise ValueError(f"level: agile's maneuver time must be > 0 s, got {level!r}")
        # the budget that makes the slew in T s: 0.35 of capacity in 150 s, scaled, capped
        return {"momentum_fraction": min(0.35 * 150.0 / level, 0.9)}
    return dict(TUNED_GAINS.get(family, {}))


def agile_plan(maneuver_time: float) -> Any:
    """The paper's slew planned (Eq. 8) for a maneuver time (s); cached, failures too
    (``RuntimeError`` when no start finds a feasible maneuver)."""
    result = _agile_plan(float(maneuver_time))
    if isinstance(result, RuntimeError):
        raise result
    return result


@functools.cache
def _agile_plan(maneuver_time: float) -> Any:
    from baselines.open_loop import optimize, paper_problem, paper_solution

    if maneuver_time == 150.0:
        return paper_solution()
    problem = dataclasses.replace(paper_problem(), duration=maneuver_time)
    try:
        return optimize(problem, starts=12, seed=0)
    except RuntimeError as exc:
        return exc


CLASSICAL = policy_names("benchmark")
"""The classical policies of the benchmark: the default line-up of :mod:`baselines.registry`."""

BENCHMARK_ENV_ID = "CMGSlew-v1"
"""The env id the benchmark runs the classical policies in (``training.evaluation.benchmark``)."""
BENCHMARK_SEED = 2_000_000
"""The benchmark's first held-out seed: episode ``i`` of every level uses ``seed + i``."""
BENCHMARK_EPISODES = 20
"""The benchmark's episodes per level."""


def classical_policy(name: str, family: Family, level: float, env_id: str = "CMGSlew-v0") -> Policy:
    """The classical policy ``name`` built for a family level (nominal model): the
    registry's builder (:func:`baselines.registry.build_policy`) on that level's config."""
    return build_policy(name, family.config(level, env_id), family, level)

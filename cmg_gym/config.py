"""Everything both env shells share: the validated configuration, reset-option
handling, action checks and the mapping from kernel output to ``info``."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cmg_gym import kernel
from cmg_gym.params import CMGCluster, Integrator, Spacecraft, unit_quaternion
from cmg_gym.scenarios import InitialCondition, ScenarioSettings, get_scenario

OBS_LOW = np.array([-1.0] * 4 + [-1.0] * 3 + [-1.0] * 8 + [0.0] + [0.0, 0.0], dtype=np.float32)
"""Observation lower bounds before the time and rate entries are filled in."""

RESET_OPTION_KEYS = ("quaternion", "omega", "gimbal_angles", "target_quaternion")


def _positive(name: str, value: float, allow_zero: bool = False) -> float:
    if not isinstance(value, (int, float, np.floating, np.integer)) or not math.isfinite(value):
        raise ValueError(f"{name}: must be a finite number, got {value!r}")
    if value < 0 or (value == 0 and not allow_zero):
        raise ValueError(f"{name}: must be {'>= 0' if allow_zero else '> 0'}, got {value!r}")
    return float(value)


@dataclass(frozen=True, eq=False)
class SlewConfig:
    """The constructor arguments of CMGSlew-v0, validated (see :class:`cmg_gym.env.CMGSlewEnv`)."""

    scenario: str = "paper"
    spacecraft: Spacecraft = field(default_factory=Spacecraft)
    cluster: CMGCluster = field(default_factory=CMGCluster)
    dt: float = 0.5
    substeps: int = 2
    horizon: float = 200.0
    max_yaw_offset_deg: float = 40.0
    random_max_angle_deg: float = 150.0
    random_min_measure: float = 0.4
    attitude_weight: float = 1.0
    singularity_weight: float = 0.5
    singularity_threshold: float = 0.5
    effort_weight: float = 0.01
    body_rate_weight: float = 0.1
    body_rate_scale: float = 0.05
    terminate_on_singularity: float | None = None
    singularity_penalty: float = 50.0
    success_attitude_deg: float = 1.0
    success_rate: float = 1e-3
    omega_bound: float = 1.0

    def __post_init__(self) -> None:
        get_scenario(self.scenario)
        if not isinstance(self.spacecraft, Spacecraft):
            raise ValueError(f"spacecraft: expected a Spacecraft, got {type(self.spacecraft)}")
        if not isinstance(self.cluster, CMGCluster):
            raise ValueError(f"cluster: expected a CMGCluster, got {type(self.cluster)}")
        integ = Integrator(self.dt, self.substeps)
        object.__setattr__(self, "dt", integ.dt)
        object.__setattr__(self, "substeps", integ.substeps)
        for name in ("horizon", "singularity_threshold", "body_rate_scale", "omega_bound"):
            object.__setattr__(self, name, _positive(name, getattr(self, name)))
        for name in (
            "attitude_weight",
            "singularity_weight",
            "effort_weight",
            "body_rate_weight",
            "singularity_penalty",
            "success_attitude_deg",
            "success_rate",
        ):
            object.__setattr__(self, name, _positive(name, getattr(self, name), allow_zero=True))
        if self.horizon < self.dt:
            raise ValueError(f"horizon: must be >= dt = {self.dt}, got {self.horizon}")
        if self.terminate_on_singularity is not None:
            object.__setattr__(
                self,
                "terminate_on_singularity",
                _positive("terminate_on_singularity", self.terminate_on_singularity),
            )
        object.__setattr__(
            self,
            "settings",
            ScenarioSettings(
                max_yaw_offset=math.radians(
                    _positive("max_yaw_offset_deg", self.max_yaw_offset_deg, allow_zero=True)
                ),
                random_max_angle=math.radians(
                    _positive("random_max_angle_deg", self.random_max_angle_deg)
                ),
                random_min_measure=self.random_min_measure,
            ),
        )
        p = np.zeros(kernel.PARAM_SIZE)
        p[kernel.P_DT] = self.dt
        p[kernel.P_MAX_RATE] = self.cluster.max_gimbal_rate
        p[kernel.P_H] = self.cluster.wheel_momentum
        p[kernel.P_DELTA] = self.cluster.pyramid_angle
        p[kernel.P_HORIZON] = self.horizon
        p[kernel.P_OMEGA_BOUND] = self.omega_bound
        p[kernel.P_W_ATT] = self.attitude_weight
        p[kernel.P_W_SING] = self.singularity_weight
        p[kernel.P_M_SAFE] = self.singularity_threshold
        p[kernel.P_W_EFFORT] = self.effort_weight
        p[kernel.P_W_RATE] = self.body_rate_weight
        p[kernel.P_RATE_SCALE] = self.body_rate_scale
        p[kernel.P_COS_DELTA] = math.cos(self.cluster.pyramid_angle)
        p[kernel.P_SIN_DELTA] = math.sin(self.cluster.pyramid_angle)
        p.setflags(write=False)
        object.__setattr__(self, "kernel_params", p)
        # Number of control intervals in an episode; the last may end at the horizon exactly.
        object.__setattr__(self, "max_steps", int(math.ceil(self.horizon / self.dt - 1e-9)))

    @property
    def observation_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(low, high) of the 18-entry observation; see the env docstring."""
        high = np.array(
            [1.0] * 4
            + [self.omega_bound] * 3
            + [1.0] * 8
            + [self.cluster.max_singularity_measure, self.horizon, self.horizon],
            dtype=np.float32,
        )
        low = OBS_LOW.copy()
        low[4:7] = -self.omega_bound
        return low, high

    def initial_condition(
        self, rng: np.random.Generator, options: dict[str, Any] | None
    ) -> InitialCondition:
        """The scenario's draw, with any reset options of CONVENTIONS.md applied."""
        ic = get_scenario(self.scenario)(rng, self.settings, self.cluster)
        if not options:
            return ic
        unknown = set(options) - set(RESET_OPTION_KEYS) - {"reset_mask"}
        if unknown:
            raise ValueError(
                f"reset options: unknown keys {sorted(unknown)}; known: {list(RESET_OPTION_KEYS)}"
            )
        values = {k: getattr(ic, k) for k in RESET_OPTION_KEYS}
        for key, shape in (
            ("quaternion", 4),
            ("omega", 3),
            ("gimbal_angles", 4),
            ("target_quaternion", 4),
        ):
            if key not in options or options[key] is None:
                continue
            if key in ("quaternion", "target_quaternion"):
                values[key] = np.array(unit_quaternion(options[key], f"options[{key!r}]"))
                continue
            arr = np.asarray(options[key], dtype=np.float64)
            if arr.shape != (shape,):
                raise ValueError(f"options[{key!r}]: expected shape ({shape},), got {arr.shape}")
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"options[{key!r}]: must be finite, got {arr.tolist()}")
            values[key] = arr.copy()
        return InitialCondition(**values)


class ConfigProperties:
    """The read-only properties both env shells derive from their ``config``."""

    config: SlewConfig

    @property
    def dt(self) -> float:
        """Control interval (s)."""
        return self.config.dt

    @property
    def max_gimbal_rate(self) -> float:
        """Gimbal rate (rad/s) that an action of 1 commands."""
        return self.config.cluster.max_gimbal_rate


def pack_states(ics: list[InitialCondition]) -> tuple[np.ndarray, np.ndarray]:
    """The kernel's packed states ``[q, omega, sigma]`` ``(k, 11)`` and target quaternions
    ``(k, 4)`` of initial conditions, quaternions renormalized (one code path for both
    envs, so their states agree to the bit)."""
    x = np.array([np.concatenate([ic.quaternion, ic.omega, ic.gimbal_angles]) for ic in ics])
    x[:, :4] /= np.sqrt(np.einsum("ij,ij->i", x[:, :4], x[:, :4]))[:, None]
    qt = np.array([ic.target_quaternion for ic in ics], dtype=np.float64)
    return x, qt


def check_actions(actions: Any, shape: tuple[int, ...]) -> np.ndarray:
    """Actions of the given shape as a contiguous, writable float32 or float64 array (the
    kernel's compiled variants; anything else is copied into one, so an odd input never
    costs a fresh compilation); ``ValueError`` on a wrong shape. NaN/inf are rejected by
    :func:`cmg_gym.kernel.step`, before any env state changes."""
    a = np.asarray(actions)
    if (
        (a.dtype != np.float32 and a.dtype != np.float64)
        or not a.flags.c_contiguous
        or not a.flags.writeable
    ):
        try:
            a = np.array(a, dtype=np.float32 if a.dtype == np.float32 else np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"action: expected numbers, got {actions!r}") from exc
    if a.shape != shape:
        raise ValueError(f"action: expected shape {shape}, got {a.shape}")
    return a


def observation_array(observation: Any, dtype: type) -> np.ndarray:
    """CMGSlew-v0 observations as an array of ``dtype``, of shape (18,) or (N, 18) (what a
    policy's ``predict`` takes); ``ValueError`` otherwise."""
    obs = np.asarray(observation, dtype=dtype)
    if obs.shape[-1:] != (kernel.OBS_SIZE,) or obs.ndim not in (1, 2):
        raise ValueError(f"observation: expected shape (18,) or (N, 18), got {obs.shape}")
    return obs


def decode_observation(obs: np.ndarray) -> dict[str, np.ndarray]:
    """Split CMGSlew-v0 observations ``(..., 18)`` into named float64 parts.

    Keys: ``error_quaternion`` (..., 4) = conj(q) (x) q_target; ``omega`` (..., 3);
    ``gimbal_angles`` (..., 4) in (-pi, pi] from the sin/cos pairs;
    ``singularity_measure`` (...); ``time`` and ``time_left`` (...) in s.
    """
    o = np.asarray(obs, dtype=np.float64)
    if o.shape[-1:] != (18,):
        raise ValueError(f"observation: expected last axis of size 18, got shape {o.shape}")
    return {
        "error_quaternion": o[..., 0:4],
        "omega": o[..., 4:7],
        "gimbal_angles": np.arctan2(o[..., 7:11], o[..., 11:15]),
        "singularity_measure": o[..., 15],
        "time": o[..., 16],
        "time_left": o[..., 17],
    }

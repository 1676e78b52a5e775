"""What both env shells share before and around a step: the validated configuration
(:class:`SlewConfig`, with the kernel's parameters), reset-option and seed checks,
action checks, and reading observations. The step outcome (rewards, episode ends,
``info``) is :mod:`cmg_gym.transition`."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from cmg_gym import kernel, tasks
from cmg_gym import layout as L
from cmg_gym.params import CMGCluster, Integrator, Spacecraft, real_array, real_number
from cmg_gym.scenarios import BATCH_SAMPLERS, ScenarioSettings, get_scenario

OBS_LOW = np.array([-1.0] * 4 + [-1.0] * 3 + [-1.0] * 8 + [0.0] + [0.0, 0.0], dtype=np.float32)
"""Observation lower bounds before the rate entries are filled in."""

RESET_OPTION_KEYS = ("quaternion", "omega", "gimbal_angles", "target_quaternion")
_OPTION_SIZES = {"quaternion": 4, "omega": 3, "gimbal_angles": 4, "target_quaternion": 4}

MAX_GIMBAL_TURN_PER_SUBSTEP = 2.0 * math.pi
"""Largest gimbal-angle change (rad) in one RK4 substep that the config accepts. The CMG
torque turns with the gimbal angle, sampled at three stage points per substep; beyond a
full turn per substep RK4 aliases the gimbal motion altogether (measured: NaN within a
few steps from about 50 rad). Accuracy needs far less: README, "Integration accuracy"."""

MAX_BODY_TURN_PER_SUBSTEP = 2.0
"""Largest (bound on the body rate) x substep (rad) accepted, the bound being
:meth:`SlewConfig.max_body_rate` (it overestimates reachable rates about twofold). The
gyroscopic term of Eq. (14) oscillates at up to ``|omega|``, and explicit RK4 turns
unstable near 2.8 rad per step on such a mode (measured: NaN from a bound of about 8 rad,
finite at 3.4 rad)."""


GIMBAL_STEP_RATE = 0.25
"""Largest (gimbal rate-loop bandwidth, or with a motor torque limit the gimbal nutation
frequency ``h / sqrt(J_g I_min)``) x RK4 step of the gimbal dynamics: each substep is split
into as many RK4 steps as that needs (:attr:`SlewConfig.gimbal_split`). At 1 the loop's
transients broke the momentum balance by 0.4 h over a bang-bang episode at 2 substeps,
at 0.25 by 1e-3 h (measured, RK4's h^4 in between)."""


def _positive(name: str, value: object, allow_zero: bool = False, unit: str = "") -> float:
    v = real_number(value, name)
    if v < 0 or (v == 0 and not allow_zero):
        raise ValueError(f"{name}: must be {'>= 0' if allow_zero else '> 0'}{unit}, got {value!r}")
    return v


def check_seed(seed: object, name: str = "seed") -> int | None:
    """``None`` or an integer >= 0 (what Gymnasium's seeding takes), else ``ValueError``."""
    if seed is None:
        return None
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"{name}: must be None or an integer >= 0, got {seed!r}")
    return int(seed)


@dataclass(frozen=True, eq=False)
class SlewConfig:
    """The constructor arguments of CMGSlew-v0, validated (see :class:`cmg_gym.env.CMGSlewEnv`).

    Every argument is checked here, with an error naming it as the user wrote it and
    the value in the user's units, before an env exists; so are the combinations the
    integrator cannot follow (:data:`MAX_GIMBAL_TURN_PER_SUBSTEP`,
    :data:`MAX_BODY_TURN_PER_SUBSTEP`), which would otherwise turn into NaN later.
    """

    version = 0
    """The env version whose rules (observation, reward) this config holds (not an argument)."""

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
    model_uncertainty: Any = None
    sensing: Any = None
    disturbance: Any = None
    actuator: Any = None
    fault: Any = None

    def __post_init__(self) -> None:
        # Task features (cmg_gym.tasks): an instance, a dict of its fields or None; stored
        # as the instance when active and None otherwise (inactive: the nominal env).
        for name in tasks.FEATURES:
            object.__setattr__(self, name, tasks.coerce(name, getattr(self, name)))
        if not isinstance(self.scenario, str):
            raise ValueError(f"scenario: expected a scenario name (str), got {self.scenario!r}")
        get_scenario(self.scenario)
        if not isinstance(self.spacecraft, Spacecraft):
            raise ValueError(f"spacecraft: expected a Spacecraft, got {type(self.spacecraft)}")
        if not isinstance(self.cluster, CMGCluster):
            raise ValueError(f"cluster: expected a CMGCluster, got {type(self.cluster)}")
        integ = Integrator(self.dt, self.substeps)
        object.__setattr__(self, "dt", integ.dt)
        object.__setattr__(self, "substeps", integ.substeps)
        for name, unit in (
            ("horizon", " s"),
            ("singularity_threshold", ""),
            ("body_rate_scale", " rad/s"),
            ("omega_bound", " rad/s"),
        ):
            object.__setattr__(self, name, _positive(name, getattr(self, name), unit=unit))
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
            raise ValueError(f"horizon: must be >= dt = {self.dt} s, got {self.horizon} s")
        m_max = self.cluster.max_singularity_measure
        if self.terminate_on_singularity is not None:
            v = _positive("terminate_on_singularity", self.terminate_on_singularity)
            if v > m_max:
                raise ValueError(
                    f"terminate_on_singularity: must lie in (0, {m_max:.4g}] (the largest "
                    f"possible m is (4/3)^3), got {self.terminate_on_singularity!r}"
                )
            object.__setattr__(self, "terminate_on_singularity", v)
        yaw = _positive("max_yaw_offset_deg", self.max_yaw_offset_deg, allow_zero=True)
        if yaw > 180.0:
            raise ValueError(f"max_yaw_offset_deg: must lie in [0, 180] deg, got {yaw:g} deg")
        angle = _positive("random_max_angle_deg", self.random_max_angle_deg)
        if angle > 180.0:
            raise ValueError(f"random_max_angle_deg: must lie in (0, 180] deg, got {angle:g} deg")
        min_m = _positive("random_min_measure", self.random_min_measure, allow_zero=True)
        if min_m >= 1.0:
            raise ValueError(f"random_min_measure: must lie in [0, 1), got {min_m:g}")
        object.__setattr__(self, "max_yaw_offset_deg", yaw)
        object.__setattr__(self, "random_max_angle_deg", angle)
        object.__setattr__(self, "random_min_measure", min_m)
        object.__setattr__(
            self,
            "settings",
            ScenarioSettings(
                max_yaw_offset=math.radians(yaw),
                random_max_angle=math.radians(angle),
                random_min_measure=min_m,
            ),
        )
        self._check_integrator()
        p = np.zeros(L.PARAM_SIZE)
        p[L.P_DT] = self.dt
        p[L.P_MAX_RATE] = self.cluster.max_gimbal_rate
        p[L.P_HORIZON] = self.horizon
        p[L.P_OMEGA_BOUND] = self.omega_bound
        p[L.P_W_ATT] = self.attitude_weight
        p[L.P_W_SING] = self.singularity_weight
        p[L.P_M_SAFE] = self.singularity_threshold
        p[L.P_W_EFFORT] = self.effort_weight
        p[L.P_W_RATE] = self.body_rate_weight
        p[L.P_RATE_SCALE] = self.body_rate_scale
        phys = kernel.KernelModel.physical_row(
            self.spacecraft.inertia,
            self.spacecraft.inertia_inv,
            self.cluster.wheel_momentum,
            self.cluster.pyramid_angle,
        )
        object.__setattr__(
            self, "kernel_model", kernel.KernelModel(self.substeps, p, phys[None, :])
        )
        # Number of control intervals in an episode; the last may end at the horizon exactly.
        object.__setattr__(self, "max_steps", int(math.ceil(self.horizon / self.dt - 1e-9)))

    @property
    def has_task_features(self) -> bool:
        """True when any task feature of :mod:`cmg_gym.tasks` is active."""
        return any(getattr(self, name) is not None for name in tasks.FEATURES)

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
        low[L.OBS.omega] = -self.omega_bound
        return low, high

    def _check_integrator(self) -> None:
        """Refuse a dt, substeps, max_gimbal_rate, wheel_momentum or inertia whose dynamics
        the fixed-step RK4 cannot follow (they end in NaN a few steps in)."""
        hs = self.dt / self.substeps
        turn = self.cluster.max_gimbal_rate * hs
        if turn > MAX_GIMBAL_TURN_PER_SUBSTEP:
            need = math.ceil(self.cluster.max_gimbal_rate * self.dt / MAX_GIMBAL_TURN_PER_SUBSTEP)
            raise ValueError(
                f"dt, substeps, max_gimbal_rate: at max_gimbal_rate {self.cluster.max_gimbal_rate:g} "
                f"rad/s, dt {self.dt:g} s and substeps {self.substeps} a gimbal turns up to "
                f"{turn:.3g} rad per RK4 substep; the integrator needs <= pi/2: use substeps "
                f">= {need}, a shorter dt or a lower max_gimbal_rate"
            )
        omega = self.max_body_rate(np.zeros(3))
        if omega * hs > MAX_BODY_TURN_PER_SUBSTEP:
            raise ValueError(
                f"spacecraft, wheel_momentum, dt, substeps: with wheel_momentum up to "
                f"{self._max_wheel_momentum:g} N m s and a smallest principal inertia of "
                f"{self._min_inertia:.4g} kg m^2 the body rate can reach {omega:.3g} rad/s, and at "
                f"dt/substeps = {hs:g} s the integrator resolves body rates up to "
                f"{MAX_BODY_TURN_PER_SUBSTEP / hs:.3g} rad/s: use more substeps, a shorter dt, "
                "a smaller wheel_momentum or a larger inertia"
            )

        a = self.actuator
        object.__setattr__(self, "gimbal_split", 1)
        if a is not None and a.gimbal_dynamics:
            self._check_gimbal_dynamics(a, hs)

    def _check_gimbal_dynamics(self, a: Any, hs: float) -> None:
        """Refuse a gimbal inertia that leaves the body none of its own across the gimbal
        axes, and gimbal dynamics too fast for :data:`Integrator.MAX_SUBSTEPS` RK4 steps;
        set :attr:`gimbal_split`."""
        i_min = self._min_inertia
        # I - J_g G G^T must stay positive definite; |G G^T| <= trace = 4 bounds it
        if 4.0 * a.gimbal_inertia >= i_min:
            raise ValueError(
                f"actuator.gimbal_inertia: must be < {i_min / 4:.4g} kg m^2 (a quarter of the "
                f"smallest principal inertia, gimbals included), got {a.gimbal_inertia!r}"
            )
        fastest = a.rate_loop_bandwidth
        if a.max_gimbal_torque > 0:
            # a saturated motor leaves the gimbal to the gyroscopic torque: it nutates
            fastest = max(fastest, self._max_wheel_momentum / math.sqrt(a.gimbal_inertia * i_min))
        split = max(1, math.ceil(fastest * hs / GIMBAL_STEP_RATE - 1e-9))
        if split * self.substeps > Integrator.MAX_SUBSTEPS:
            raise ValueError(
                f"actuator.gimbal_inertia, rate_loop_bandwidth, max_gimbal_torque: the gimbal "
                f"dynamics' fastest mode ({fastest:.3g} rad/s: the loop's bandwidth, or with a "
                f"torque limit the nutation h / sqrt(J_g I_min)) needs {split * self.substeps} "
                f"RK4 steps per interval, at most {Integrator.MAX_SUBSTEPS}: use a lower "
                "bandwidth, a larger gimbal_inertia or a shorter dt"
            )
        object.__setattr__(self, "gimbal_split", split)

    @property
    def _min_inertia(self) -> float:
        u = self.model_uncertainty
        shrink = 1.0 - (u.inertia if u is not None else 0.0)
        return float(np.linalg.eigvalsh(self.spacecraft.inertia)[0]) * shrink

    @property
    def _max_wheel_momentum(self) -> float:
        u = self.model_uncertainty
        return self.cluster.wheel_momentum * (1.0 + (u.wheel_momentum if u is not None else 0.0))

    def max_body_rate(self, omega0: np.ndarray) -> float:
        """An upper bound (rad/s) of the body rate over an episode starting at body rate
        ``omega0``: the body's momentum ``|I omega| <= |I omega0| + 8 h`` (the total momentum
        is conserved and the cluster holds at most 4 h, at the start and later; a
        disturbance torque adds to it, which the bound ignores), with the smallest
        inertia and largest ``h`` that ``model_uncertainty`` can draw."""
        inertia = self.spacecraft.inertia
        u = self.model_uncertainty
        grow = 1.0 + (u.inertia if u is not None else 0.0)
        body = float(np.linalg.norm(inertia @ omega0)) * grow
        return (body + 8.0 * self._max_wheel_momentum) / self._min_inertia

    def check_reset_options(
        self, options: object, num_envs: int | None = None
    ) -> dict[str, np.ndarray] | None:
        """Reset options validated in full, before anything is reseeded or drawn.

        Returns ``None`` (no options) or a dict of float64 arrays: for the single env
        (``num_envs`` None) each of shape ``(k,)``; for the batched env ``(k,)`` (every
        sub-env) or ``(num_envs, k)`` (row i for sub-env i), and ``reset_mask`` a bool
        ``(num_envs,)`` array. Quaternions must have unit norm (1e-6) and are
        renormalized; ``omega`` must stay within what the integrator resolves
        (:meth:`max_body_rate`). ``ValueError`` names the option.
        """
        if options is None:
            return None
        if not isinstance(options, Mapping):
            raise ValueError(
                f"reset options: expected a dict such as {{'omega': [0, 0, 0]}}, got {options!r}"
            )
        allowed = set(RESET_OPTION_KEYS) | ({"reset_mask"} if num_envs is not None else set())
        unknown = [k for k in options if k not in allowed]
        if unknown:
            raise ValueError(f"reset options: unknown keys {unknown!r}; known: {sorted(allowed)}")
        out: dict[str, np.ndarray] = {}
        for key, value in options.items():
            if value is None:
                continue
            name = f"options[{key!r}]"
            if key == "reset_mask":
                mask = np.asarray(value)
                if mask.dtype != bool or mask.shape != (num_envs,):
                    raise ValueError(
                        f"{name}: expected a boolean array of shape ({num_envs},), got {value!r}"
                    )
                out[key] = mask.copy()
                continue
            size = _OPTION_SIZES[key]
            arr = real_array(value, name)
            shapes = [(size,)] + ([(num_envs, size)] if num_envs is not None else [])
            if arr.shape not in shapes:
                want = " or ".join(str(s) for s in shapes)
                raise ValueError(f"{name}: expected shape {want}, got {arr.shape}")
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"{name}: must be finite, got {arr.tolist()}")
            if key in ("quaternion", "target_quaternion"):
                norm = np.linalg.norm(arr, axis=-1, keepdims=True)
                if np.any(np.abs(norm - 1.0) > 1e-6):
                    raise ValueError(
                        f"{name}: quaternion must have unit norm, got |q| = "
                        f"{np.ravel(norm).tolist()}"
                    )
            if key == "omega":
                hs = self.dt / self.substeps
                for w in arr.reshape(-1, 3):
                    bound = self.max_body_rate(w)
                    if bound * hs > MAX_BODY_TURN_PER_SUBSTEP:
                        raise ValueError(
                            f"{name}: |omega| = {np.linalg.norm(w):.4g} rad/s lets the body rate "
                            f"reach {bound:.3g} rad/s; at dt/substeps = {hs:g} s the integrator "
                            f"resolves up to {MAX_BODY_TURN_PER_SUBSTEP / hs:.3g} rad/s "
                            "(use more substeps or a smaller omega)"
                        )
            out[key] = arr
        return out

    def initial_states(
        self,
        rngs: Sequence[np.random.Generator],
        options: dict[str, np.ndarray] | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """The scenario's draws for one env per generator of ``rngs``, in one batched pass
        (:data:`cmg_gym.scenarios.BATCH_SAMPLERS`), with reset ``options`` (already checked
        by :meth:`check_reset_options`; each of shape ``(k,)`` for every env or ``(len(rngs),
        k)``, row j for env j) replacing the parts they name. Returns the packed states
        ``[q, omega, sigma]`` ``(len(rngs), 11)`` and target quaternions ``(len(rngs), 4)``,
        quaternions renormalized (:func:`normalize_quaternions`)."""
        x, qt = BATCH_SAMPLERS[self.scenario](rngs, self.settings, self.cluster)
        if options:
            for key, cols in (("quaternion", L.Q), ("omega", L.OMEGA), ("gimbal_angles", L.SIGMA)):
                if key in options:
                    x[:, cols] = options[key]
            if "target_quaternion" in options:
                qt[:] = options["target_quaternion"]
        normalize_quaternions(x[:, L.Q])
        return x, qt


@dataclass(frozen=True, eq=False)
class SlewConfigV1(SlewConfig):
    """The constructor arguments of CMGSlew-v1, validated (see :class:`cmg_gym.env.CMGSlewV1Env`).

    The v0 arguments with v1's defaults where v1 gives them another meaning
    (``singularity_threshold`` is the ``m`` at which the singularity term is half its
    weight; ``body_rate_scale`` the rate at which the rest term's logarithm turns),
    and the v1 reward's own weights and scales.
    """

    version = 1

    singularity_weight: float = 1.0
    singularity_threshold: float = 0.1
    effort_weight: float = 1.0
    body_rate_weight: float = 0.5
    body_rate_scale: float = 1e-4
    attitude_scale_deg: float = 0.01
    gimbal_return_weight: float = 0.5
    gimbal_return_scale_deg: float = 0.5
    smoothness_weight: float = 0.05

    def __post_init__(self) -> None:
        super().__post_init__()
        for name, zero in (
            ("attitude_scale_deg", False),
            ("gimbal_return_weight", True),
            ("gimbal_return_scale_deg", False),
            ("smoothness_weight", True),
        ):
            object.__setattr__(self, name, _positive(name, getattr(self, name), allow_zero=zero))
        # cmg_gym.kernel_v1's parameters, computed as cmg_gym.transition's reference does
        p = np.empty(L.V1_PARAM_SIZE)
        p[L.V1_ATT_SCALE] = math.radians(self.attitude_scale_deg)
        p[L.V1_ATT_DEN] = math.log1p(math.pi / p[L.V1_ATT_SCALE])
        p[L.V1_RATE_SCALE], p[L.V1_OMEGA_BOUND] = self.body_rate_scale, self.omega_bound
        p[L.V1_RATE_DEN] = math.log1p(self.omega_bound / self.body_rate_scale)
        p[L.V1_RET_SCALE] = math.radians(self.gimbal_return_scale_deg)
        p[L.V1_RET_DEN] = math.log1p(2.0 * math.pi / p[L.V1_RET_SCALE])
        p[L.V1_C_ATT] = -self.attitude_weight * 0.5
        p[L.V1_C_RATE] = -self.body_rate_weight
        p[L.V1_C_SING] = -self.singularity_weight * self.singularity_threshold
        p[L.V1_M_S] = self.singularity_threshold
        p[L.V1_C_RETURN] = -self.gimbal_return_weight * 0.5
        p[L.V1_C_EFFORT] = -self.effort_weight
        p[L.V1_C_SMOOTH] = -self.smoothness_weight * 0.25
        threshold = self.terminate_on_singularity
        p[L.V1_THRESHOLD] = math.nan if threshold is None else threshold
        p[L.V1_PENALTY] = -self.singularity_penalty
        p.setflags(write=False)
        object.__setattr__(self, "v1_params", p)

    @property
    def observation_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(low, high) of the 32-entry v1 observation; see the env docstring."""
        low0, high0 = super().observation_bounds
        extra = L.OBS_V1.size - L.OBS_SIZE
        low = np.concatenate([low0, -np.ones(extra, dtype=np.float32)])
        high = np.concatenate([high0, np.ones(extra, dtype=np.float32)])
        return low, high


PLAIN_DATA_KWARGS: dict[str, type] = {"cluster": CMGCluster, "spacecraft": Spacecraft}
"""Env kwargs that are parameter dataclasses, which :func:`make_config` also takes as a
mapping of their fields (a YAML training config's ``env_kwargs``, a recorded agent's
JSON): ``cluster={"max_gimbal_rate": 0.05}`` is ``cluster=CMGCluster(max_gimbal_rate=0.05)``."""


def _from_mapping(name: str, cls: type, value: dict[str, Any]) -> Any:
    """``cls(**value)``, its errors naming ``name.field`` (one line)."""
    known = [f.name for f in fields(cls)]
    unknown = [k for k in value if k not in known]
    if unknown:
        raise ValueError(
            f"{name}.{unknown[0]}: unknown field of {cls.__name__}; known: {', '.join(known)}"
        )
    try:
        return cls(**value)
    except ValueError as exc:
        raise ValueError(f"{name}.{exc}") from None


def make_config(cls: type[SlewConfig], kwargs: dict[str, Any]) -> SlewConfig:
    """``cls(**kwargs)`` with an unknown argument named in a ``ValueError`` (not a
    ``TypeError`` from the dataclass); ``cluster`` and ``spacecraft`` may be mappings of
    their fields (:data:`PLAIN_DATA_KWARGS`), built here."""
    known = {f.name for f in fields(cls)}
    unknown = [k for k in kwargs if k not in known]
    if unknown:
        raise ValueError(
            f"unknown argument(s) {unknown!r} for {cls.__name__}; known: {', '.join(sorted(known))}"
        )
    kwargs = {
        k: _from_mapping(k, PLAIN_DATA_KWARGS[k], v)
        if k in PLAIN_DATA_KWARGS and isinstance(v, dict)
        else v
        for k, v in kwargs.items()
    }
    return cls(**kwargs)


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


def normalize_quaternions(q: np.ndarray) -> None:
    """Divide each quaternion row of ``q`` ``(k, 4)`` by its norm, in place.

    The squared norm is summed as ``(q0^2 + q2^2) + (q1^2 + q3^2)``, written out: the
    order in which numpy's einsum summed it here (AVX2), which the recorded digests
    hold; einsum's own order depends on the machine's vector width."""
    sq = q * q
    q /= np.sqrt((sq[:, 0] + sq[:, 2]) + (sq[:, 1] + sq[:, 3]))[:, None]


def check_actions(actions: Any, shape: tuple[int, ...]) -> np.ndarray:
    """Actions of the given shape as a contiguous, writable float32 or float64 array (the
    kernel's compiled variants; anything else is copied into one, so an odd input never
    costs a fresh compilation); ``ValueError`` on a wrong shape or on entries that are
    not real numbers (bools, strings, complex numbers). NaN/inf are rejected by
    :func:`cmg_gym.kernel.step`, before any env state changes."""
    a = np.asarray(actions)
    if a.dtype != np.float32 and a.dtype != np.float64:
        if a.dtype.kind not in "fiu":
            raise ValueError(f"action: expected real numbers, got {actions!r}")
        a = np.array(a, dtype=np.float64)
    elif not a.flags.c_contiguous or not a.flags.writeable:
        a = np.array(a)
    if a.shape != shape:
        raise ValueError(f"action: expected shape {shape}, got {a.shape}")
    return a


OBSERVATION_SIZES = (L.OBS_SIZE, L.OBS_V1.size)
"""Observation sizes of the CMGSlew versions; each starts with v0's 18 entries."""


def observation_array(observation: Any, dtype: type) -> np.ndarray:
    """CMGSlew observations (v0's 18 entries or v1's 32) as an array of ``dtype``, of
    shape (k,) or (N, k) (what a policy's ``predict`` takes); ``ValueError`` otherwise."""
    obs = np.asarray(observation, dtype=dtype)
    if obs.ndim not in (1, 2) or obs.shape[-1] not in OBSERVATION_SIZES:
        raise ValueError(
            f"observation: expected shape (k,) or (N, k) with k in {OBSERVATION_SIZES}, "
            f"got {obs.shape}"
        )
    return obs


def decode_observation(obs: np.ndarray) -> dict[str, np.ndarray]:
    """Split CMGSlew observations ``(..., 18)`` (v0) or ``(..., 32)`` (v1) into the named
    float64 parts of v0's first 18 entries.

    Keys: ``error_quaternion`` (..., 4) = conj(q) (x) q_target; ``omega`` (..., 3);
    ``gimbal_angles`` (..., 4) in (-pi, pi] from the sin/cos pairs;
    ``singularity_measure`` (...); ``time`` and ``time_left`` (...) in s.
    """
    o = np.asarray(obs, dtype=np.float64)
    if o.ndim == 0 or o.shape[-1] not in OBSERVATION_SIZES:
        raise ValueError(
            f"observation: expected a last axis of size {OBSERVATION_SIZES}, got shape {o.shape}"
        )
    return {
        "error_quaternion": o[..., L.OBS.error_quaternion],
        "omega": o[..., L.OBS.omega],
        "gimbal_angles": np.arctan2(o[..., L.OBS.sin_sigma], o[..., L.OBS.cos_sigma]),
        "singularity_measure": o[..., L.OBS.singularity_measure],
        "time": o[..., L.OBS.time],
        "time_left": o[..., L.OBS.time_left],
    }

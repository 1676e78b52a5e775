"""Task features that make the slew harder: model uncertainty, sensing, disturbances,
actuator realism and gimbal faults, as parameters of the one simulator.

Each feature is a frozen, validated dataclass given to the env as a keyword argument
(``model_uncertainty=``, ``sensing=``, ``disturbance=``, ``actuator=``, ``fault=``; a
dict of its fields works too). Off by default, and at zero size a feature is inactive:
it draws nothing from the env's generator and changes no arithmetic, so the env is
bit for bit the nominal one (tested). What varies per episode is drawn at reset,
after the scenario's initial state, from the env's own generator (so sub-env ``i`` of
the batched env seeded ``seed + i`` is the single env seeded so), and reported in
``info["task"]``.

Where each acts in a step (:class:`TaskState`, used by both env shells):

1. actuator: the commanded rates pass through a first-order lag, an acceleration
   limit and rate noise before the kernel holds them over the interval; a stuck
   gimbal's rate is 0 from its fault time on;
2. the kernel integrates Eq. (14) with the episode's true inertia, wheel momentum and
   pyramid angle (its physical rows), the CMGs' tilted axes (misalignment) and the
   disturbance torque, held over the interval, evaluated at the interval's start; with
   gimbal inertia the rates of step 1 are the commands of each gimbal motor's rate loop
   and the actual gimbal rates are integrated with the body;
3. sensing: the observation's attitude and body rate are the measured ones (truth
   plus a per-episode bias and white noise); rewards, success and ``info`` keep the
   truth.

Controllers built from the env's ``config`` know only the nominal model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from cmg_gym import layout as L
from cmg_gym import physics
from cmg_gym.kernel import KernelModel
from cmg_gym.params import Spacecraft, real_number


def _bounded(name: str, value: object, lo: float, hi: float | None, unit: str) -> float:
    """``value`` as a float in ``[lo, hi]`` (``hi`` None: no upper bound), or ``ValueError``
    naming ``name`` and the bound (NaN and inf included, which :func:`real_number` would
    only call not finite)."""
    where = f"must be >= {lo:g}{unit}" if hi is None else f"must lie in [{lo:g}, {hi:g}]{unit}"
    if isinstance(value, (float, np.floating)) and not math.isfinite(value):
        raise ValueError(f"{name}: {where} (finite), got {value!r}")
    v = real_number(value, name)
    if v < lo or (hi is not None and v > hi):
        raise ValueError(f"{name}: {where}, got {value!r}")
    return v


def _validated(obj: Any, bounds: dict[str, tuple[float, float | None, str]]) -> None:
    kwarg = {cls: key for key, cls in FEATURES.items()}.get(type(obj), type(obj).__name__)
    for name, (lo, hi, unit) in bounds.items():
        prefix = f"{kwarg}.{name}"
        object.__setattr__(obj, name, _bounded(prefix, getattr(obj, name), lo, hi, unit))


@dataclass(frozen=True)
class ModelUncertainty:
    """The true spacecraft and cluster, drawn per episode around the nominal ones.

    ``inertia``: each principal-axis inertia scaled by ``1 + u``, ``u`` uniform in
    ``+-inertia`` (``I = D I0 D``, ``D = diag(sqrt(1 + u))``: symmetric, positive
    definite, products of inertia scaled with their axes; drawn again until the
    triangle inequality of a rigid body holds); ``wheel_momentum``: ``h`` scaled by
    ``1 + u``, ``u`` uniform in ``+-wheel_momentum``; ``pyramid_angle_deg``: delta
    offset by a uniform draw in ``+-pyramid_angle_deg``; ``misalignment_deg``: each CMG's
    mounting tilted, its whole frame (gimbal axis, and the rotor's direction at sigma = 0)
    turned by its own small rotation, about an axis uniform on the sphere by an angle
    uniform in ``[0, misalignment_deg]`` (drawn after the others, and only when > 0).

    Which model sees what: the dynamics and ``info``'s momenta (``cmg_momentum``,
    ``total_momentum_inertial``) are the true cluster's, so the total momentum stays
    conserved in ``info``; the singularity measure (observation, reward, termination,
    ``info``) is the untilted pyramid's at the true gimbal angles (with the drawn delta,
    as before), since it is what a controller computes from its gimbal angles with the
    model it has; and controllers built from the env's ``config`` have the ideal pyramid.
    ``info["task"]["misalignment_deg"]`` ``(4, 3)``: each CMG's rotation vector in deg.
    """

    inertia: float = 0.0
    wheel_momentum: float = 0.0
    pyramid_angle_deg: float = 0.0
    misalignment_deg: float = 0.0

    def __post_init__(self) -> None:
        _validated(
            self,
            {"inertia": (0, 0.9, ""), "wheel_momentum": (0, 0.9, ""),
             "pyramid_angle_deg": (0, 30.0, " deg"), "misalignment_deg": (0, 10.0, " deg")},
        )  # fmt: skip

    @property
    def active(self) -> bool:
        return any(getattr(self, f.name) > 0 for f in fields(self))


@dataclass(frozen=True)
class Sensing:
    """Attitude and rate measurement errors in the observation (the truth stays in ``info``).

    The measured attitude is ``q (x) dq``, ``dq`` a small body-frame rotation: a
    per-episode bias of ``attitude_bias_deg`` about a random axis, then white noise of
    ``attitude_noise_deg`` (1 sigma, per axis) each step. The measured body rate adds a
    per-episode bias of size ``rate_bias`` (rad/s, random direction) and white noise of
    ``rate_noise`` (rad/s, 1 sigma, per axis).
    """

    attitude_noise_deg: float = 0.0
    attitude_bias_deg: float = 0.0
    rate_noise: float = 0.0
    rate_bias: float = 0.0

    def __post_init__(self) -> None:
        _validated(
            self,
            {"attitude_noise_deg": (0, 10.0, " deg"), "attitude_bias_deg": (0, 10.0, " deg"),
             "rate_noise": (0, 0.1, " rad/s"), "rate_bias": (0, 0.1, " rad/s")},
        )  # fmt: skip

    @property
    def active(self) -> bool:
        return any(getattr(self, f.name) > 0 for f in fields(self))


@dataclass(frozen=True)
class Disturbance:
    """An external torque on the body: constant plus a gravity-gradient-like term.

    ``constant_torque``: N m, in a random body direction drawn per episode;
    ``gravity_gradient_rate``: an orbital rate ``n`` (rad/s; LEO ~0.0011) giving
    ``3 n^2 r x (I r)`` with ``r`` the nadir direction in body axes, the nadir fixed
    in inertial space along a direction drawn per episode (a 200 s episode is a few
    percent of an orbit).
    """

    constant_torque: float = 0.0
    gravity_gradient_rate: float = 0.0

    def __post_init__(self) -> None:
        _validated(
            self,
            {"constant_torque": (0, 1000.0, " N m"), "gravity_gradient_rate": (0, 0.1, " rad/s")},
        )

    @property
    def active(self) -> bool:
        return self.constant_torque > 0 or self.gravity_gradient_rate > 0


@dataclass(frozen=True)
class Actuator:
    """Gimbal-rate servo realism, applied to the commanded rates each interval.

    ``lag_time_constant`` (s): the applied rate follows the command through a
    first-order lag, ``r_k = r_(k-1) + (1 - exp(-dt / tau)) (r_cmd - r_(k-1))``;
    ``max_gimbal_acceleration`` (rad/s^2, 0: none): ``|r_k - r_(k-1)| <= a_max dt``;
    ``rate_noise`` (rad/s, 1 sigma): white noise on the command. The rates are held
    over each interval, as in the nominal env; the result is clipped to
    ``max_gimbal_rate``. Order: noise, lag, acceleration limit, rate limit.

    Gimbal dynamics, with ``gimbal_inertia`` ``J_g`` > 0 (kg m^2, each gimbal with its
    rotor about the gimbal axis; 0: none, the paper's model): the rates above are then
    the commands of a rate loop in each gimbal's motor, and the actual gimbal rates are
    a state integrated with the body (the kernel's RK4). The motor asks for
    ``J_g k (r - v)`` (``k`` = ``rate_loop_bandwidth``, rad/s; ``r`` the command, ``v``
    the actual rate) plus the gyroscopic load ``h gt . omega`` that the body rate puts on
    the gimbal, so unsaturated ``v_dot = k (r - v)`` relative to the body; the motor
    torque is clipped to ``+-max_gimbal_torque`` (N m; 0: no limit), and then the rate
    falls behind (``J_g v_dot = u_max + h gt . omega - J_g gg . omega_dot``). The body
    feels the gimbals' momentum ``J_g G v`` and their reaction, as Basilisk's
    ``vscmgStateEffector`` (balanced wheels, equal gimbal-frame inertias across the
    axis, so the cluster's inertia is constant and inside the spacecraft's):
    ``(I - J_g G G^T) omega_dot = -omega x L - C v - G F + e``, ``F`` the gimbals' net
    torques. ``info["gimbal_rates"]`` is then the actual rates at the step's end, and
    every episode starts with the gimbals at rest. ``J_g = 0`` is the nominal env bit
    for bit; a torque limit needs ``J_g > 0``.
    """

    lag_time_constant: float = 0.0
    max_gimbal_acceleration: float = 0.0
    rate_noise: float = 0.0
    gimbal_inertia: float = 0.0
    rate_loop_bandwidth: float = 4.0
    max_gimbal_torque: float = 0.0

    def __post_init__(self) -> None:
        _validated(
            self,
            {"lag_time_constant": (0, 100.0, " s"), "max_gimbal_acceleration": (0, None, " rad/s^2"),
             "rate_noise": (0, 1.0, " rad/s"), "gimbal_inertia": (0, None, " kg m^2"),
             "rate_loop_bandwidth": (0, None, " rad/s"), "max_gimbal_torque": (0, None, " N m")},
        )  # fmt: skip
        if self.gimbal_inertia > 0 and self.rate_loop_bandwidth <= 0:
            raise ValueError(
                "actuator.rate_loop_bandwidth: must be > 0 rad/s with gimbal_inertia > 0, "
                f"got {self.rate_loop_bandwidth!r}"
            )
        if self.max_gimbal_torque > 0 and self.gimbal_inertia == 0:
            raise ValueError(
                "actuator.max_gimbal_torque: a torque limit needs gimbal_inertia > 0 kg m^2 "
                f"(a gimbal without inertia has no torque to limit), got gimbal_inertia 0 and "
                f"max_gimbal_torque {self.max_gimbal_torque!r}"
            )

    @property
    def shapes_command(self) -> bool:
        """True when noise, lag or an acceleration limit act on the commanded rates."""
        return self.lag_time_constant > 0 or self.max_gimbal_acceleration > 0 or self.rate_noise > 0

    @property
    def gimbal_dynamics(self) -> bool:
        """True when the gimbals have inertia and motors (the rates are a state)."""
        return self.gimbal_inertia > 0

    @property
    def active(self) -> bool:
        return self.shapes_command or self.gimbal_dynamics


@dataclass(frozen=True)
class GimbalFault:
    """One gimbal sticks: with ``probability`` per episode, a gimbal drawn uniformly
    stops at a time uniform in ``[time_min, time_max]`` s (rounded up to a control
    interval) and stays where it is to the end, leaving three CMGs and no null space."""

    probability: float = 0.0
    time_min: float = 0.0
    time_max: float = 150.0

    def __post_init__(self) -> None:
        _validated(self, {"probability": (0, 1.0, ""), "time_min": (0, None, " s"),
                          "time_max": (0, None, " s")})  # fmt: skip
        if self.time_max < self.time_min:
            raise ValueError(
                f"GimbalFault.time_max: must be >= time_min = {self.time_min} s, got {self.time_max}"
            )

    @property
    def active(self) -> bool:
        return self.probability > 0


FEATURES: dict[str, type] = {
    "model_uncertainty": ModelUncertainty,
    "sensing": Sensing,
    "disturbance": Disturbance,
    "actuator": Actuator,
    "fault": GimbalFault,
}
"""Env keyword argument -> feature class."""


def coerce(name: str, value: object) -> Any:
    """The feature ``name`` from ``None``, an instance or a dict of its fields; ``None``
    when inactive (so an inactive feature costs nothing)."""
    cls = FEATURES[name]
    if value is None:
        return None
    if isinstance(value, dict):
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(value) - known)
        if unknown:
            raise ValueError(f"{name}: unknown keys {unknown}; known: {sorted(known)}")
        value = cls(**value)
    if not isinstance(value, cls):
        raise ValueError(
            f"{name}: expected a {cls.__name__} or a dict of its fields, got {value!r}"
        )
    return value if value.active else None


# -- per-episode draws and the per-step functions ----------------------------------


def _unit_rows(v: np.ndarray) -> np.ndarray:
    """Rows ``(k, 3)`` divided by their norms, summed in a fixed order (numpy's norm of
    one vector goes through BLAS, whose order depends on the machine; this is the order
    it took here)."""
    return v / np.sqrt((v[:, 0] * v[:, 0] + v[:, 1] * v[:, 1]) + v[:, 2] * v[:, 2])[:, None]


def _draw_inertia(gens: list[np.random.Generator], nominal: np.ndarray, size: float) -> np.ndarray:
    """:class:`ModelUncertainty`'s inertias ``(k, 3, 3)``, one per generator: ``D I0 D`` with
    ``D = diag(sqrt(1 + u))``, drawn again (up to 100 times) until the principal moments
    obey the triangle inequality; each round draws only for the envs still rejected."""
    k = len(gens)
    out = np.empty((k, 3, 3))
    pending = np.arange(k)
    for _ in range(100):
        d = np.sqrt(1.0 + np.array([gens[i].uniform(-size, size, 3) for i in pending]))
        candidates = nominal * (d[:, :, None] * d[:, None, :])  # I0 * outer(d, d)
        e = np.linalg.eigvalsh(candidates)
        out[pending] = candidates
        ok = (e[:, 0] > 0) & (e[:, 0] + e[:, 1] >= e[:, 2])
        pending = pending[~ok]
        if len(pending) == 0:
            break
    for i in pending:  # never accepted: the last draw, if it is a rigid body at all
        Spacecraft(out[i])
    return out


def _small_rotation(rotvec: np.ndarray) -> np.ndarray:
    """Quaternions ``(..., 4)`` of rotation vectors ``(..., 3)``."""
    angle = np.linalg.norm(rotvec, axis=-1, keepdims=True)
    half = 0.5 * angle
    axis = np.divide(rotvec, angle, out=np.zeros_like(rotvec), where=angle > 0)
    return np.concatenate([np.cos(half), np.sin(half) * axis], axis=-1)


class TaskState:
    """The task features' per-env state for a batch of ``n`` envs, and what they do in a
    step. Built for an env ``config``; a feature that is off adds no state and no work."""

    def __init__(self, config: Any, n: int) -> None:
        self.config = config
        self.n = n
        steps = config.max_steps
        self.uncertainty: ModelUncertainty | None = config.model_uncertainty
        self.sensing: Sensing | None = config.sensing
        self.disturbance: Disturbance | None = config.disturbance
        self.actuator: Actuator | None = config.actuator
        self.fault: GimbalFault | None = config.fault
        self.active = any(
            f is not None
            for f in (self.uncertainty, self.sensing, self.disturbance, self.actuator, self.fault)
        )
        model = config.kernel_model
        self.phys = np.repeat(model.phys, n, axis=0) if self.uncertainty else None
        self._model = None
        self._info: dict[str, Any] | None = None
        if self.uncertainty:
            self.inertia = np.repeat(config.spacecraft.inertia[None], n, axis=0)
            self.wheel_momentum = np.full(n, config.cluster.wheel_momentum)
            self.pyramid_angle = np.full(n, config.cluster.pyramid_angle)
        # The kernel's CMG axes rows: with misalignment, and for gimbal dynamics (which
        # compute with the axes); per env where anything is drawn per episode.
        self.tilted = bool(self.uncertainty and self.uncertainty.misalignment_deg > 0)
        self.gimbal_dynamics = bool(self.actuator and self.actuator.gimbal_dynamics)
        self.axes = self.gimbal = None
        if self.tilted:
            self.rotvec = np.zeros((n, 4, 3))
        if self.tilted or self.gimbal_dynamics:
            ks, kc, gg = physics.cmg_axes(config.cluster.pyramid_angle)
            rows = n if self.uncertainty else 1
            self.axes = np.repeat(KernelModel.axes_rows(ks, kc)[None], rows, axis=0)
            if self.gimbal_dynamics:
                self.gimbal = np.repeat(
                    self._gimbal_rows(config.spacecraft.inertia, gg)[None], rows, axis=0
                )
                self.gimbal_rate = np.zeros((n, 4))
        if self.sensing:
            self.att_bias = np.zeros((n, 3))
            self.rate_bias = np.zeros((n, 3))
            self.noise = np.zeros((n, steps + 1, 6))
        if self.disturbance:
            self.torque_const = np.zeros((n, 3))
            self.nadir = np.zeros((n, 3))
        if self.actuator:
            self.applied = np.zeros((n, 4))
            self.rate_noise = np.zeros((n, steps, 4))
        if self.fault:
            self.fault_gimbal = np.full(n, -1)
            self.fault_step = np.full(n, np.iinfo(np.int64).max)

    # -- reset -------------------------------------------------------------

    def draw(self, idx: np.ndarray, rngs: list[np.random.Generator]) -> None:
        """New episodes for envs ``idx``, each drawing from ``rngs[i]`` (after the scenario).

        One feature at a time for all of them: each env draws from its own generator in
        the order of the features below, as the single env does, and the arithmetic runs
        over the batch (row by row the same operations, so the same bits)."""
        cfg = self.config
        steps = cfg.max_steps
        self._model = self._info = None
        gens = [rngs[i] for i in idx]
        u = self.uncertainty
        if u:
            inertia = _draw_inertia(gens, cfg.spacecraft.inertia, u.inertia)
            dh = np.array([g.uniform(-u.wheel_momentum, u.wheel_momentum) for g in gens])
            h = cfg.cluster.wheel_momentum * (1.0 + dh)
            offset = [g.uniform(-u.pyramid_angle_deg, u.pyramid_angle_deg) for g in gens]
            delta = cfg.cluster.pyramid_angle + np.array([math.radians(v) for v in offset])
            self.inertia[idx], self.wheel_momentum[idx], self.pyramid_angle[idx] = inertia, h, delta
            phys = self.phys
            phys[idx, L.PHYS_J] = inertia.reshape(-1, 9)
            phys[idx, L.PHYS_JINV] = np.linalg.inv(inertia).reshape(-1, 9)  # as Spacecraft's
            phys[idx, L.PHYS_H] = h
            # libm's, as KernelModel.physical_row
            phys[idx, L.PHYS_COS_DELTA] = [math.cos(d) for d in delta]
            phys[idx, L.PHYS_SIN_DELTA] = [math.sin(d) for d in delta]
            rotvec = None
            if self.tilted:
                axis = _unit_rows(np.concatenate([g.normal(size=(4, 3)) for g in gens]))
                tilt = np.concatenate([g.uniform(0.0, u.misalignment_deg, 4) for g in gens])
                rotvec = (np.radians(tilt)[:, None] * axis).reshape(-1, 4, 3)
                self.rotvec[idx] = rotvec
            if self.axes is not None:
                tilted = [physics.cmg_axes(d, None if rotvec is None else rotvec[j])
                          for j, d in enumerate(delta)]  # fmt: skip
                self.axes[idx] = [KernelModel.axes_rows(ks, kc) for ks, kc, _ in tilted]
                if self.gimbal is not None:
                    self.gimbal[idx] = [self._gimbal_rows(inertia[j], gg)
                                        for j, (_, _, gg) in enumerate(tilted)]  # fmt: skip
        s = self.sensing
        if s:
            att, rate = np.empty((len(idx), 3)), np.empty((len(idx), 3))
            for j, (i, g) in enumerate(zip(idx, gens, strict=True)):
                att[j], rate[j] = g.normal(size=3), g.normal(size=3)
                self.noise[i] = g.normal(size=(steps + 1, 6))
            self.att_bias[idx] = math.radians(s.attitude_bias_deg) * _unit_rows(att)
            self.rate_bias[idx] = s.rate_bias * _unit_rows(rate)
            self.noise[idx, :, :3] *= math.radians(s.attitude_noise_deg)
            self.noise[idx, :, 3:] *= s.rate_noise
        dist = self.disturbance
        if dist:
            torque, nadir = np.empty((len(idx), 3)), np.empty((len(idx), 3))
            for j, g in enumerate(gens):
                torque[j], nadir[j] = g.normal(size=3), g.normal(size=3)
            self.torque_const[idx] = dist.constant_torque * _unit_rows(torque)
            self.nadir[idx] = _unit_rows(nadir)
        a = self.actuator
        if a:
            if self.gimbal_dynamics:
                self.gimbal_rate[idx] = 0.0
            self.applied[idx] = 0.0
            if a.shapes_command:
                for i, g in zip(idx, gens, strict=True):
                    self.rate_noise[i] = g.normal(size=(steps, 4))
                self.rate_noise[idx] *= a.rate_noise
        f = self.fault
        if f:
            draws = np.array([(g.uniform(), g.integers(4), g.uniform(f.time_min, f.time_max))
                              for g in gens])  # fmt: skip
            hit = draws[:, 0] < f.probability
            self.fault_gimbal[idx] = np.where(hit, draws[:, 1].astype(np.int64), -1)
            # the fault acts from the first interval that starts at or after t
            first = np.ceil(draws[:, 2] / cfg.dt - 1e-9).astype(np.int64)
            self.fault_step[idx] = np.where(hit, first, np.iinfo(np.int64).max)

    def _gimbal_rows(self, inertia: np.ndarray, gimbal_axes: np.ndarray) -> np.ndarray:
        a = self.actuator
        assert a is not None
        limit = a.max_gimbal_torque if a.max_gimbal_torque > 0 else math.inf
        return KernelModel.gimbal_rows(inertia, gimbal_axes, a.gimbal_inertia,
                                       a.rate_loop_bandwidth, limit, self.config.gimbal_split)  # fmt: skip

    def model(self, rows: Any = None) -> Any:
        """The kernel model of envs ``rows`` (default all): their drawn physical rows, and
        the CMG axes and gimbal rows where misalignment or gimbal dynamics are on."""
        base = self.config.kernel_model
        if self.phys is None and self.axes is None:
            return base

        def pick(a: np.ndarray | None, per_env: bool = True) -> np.ndarray | None:
            # copies: the model's arrays are made read-only, these are redrawn in place
            if a is None or not per_env:
                return a
            return a[rows] if rows is not None else a.copy()

        per_env = self.uncertainty is not None  # else the axes and gimbal rows are shared
        if rows is None and self._model is not None:  # rebuilt after each draw
            return self._model
        phys = base.phys if self.phys is None else pick(self.phys)
        model = base.with_rows(phys, pick(self.axes, per_env), pick(self.gimbal, per_env))
        if rows is None:
            self._model = model
        return model

    def rates(self, rows: Any = slice(None)) -> np.ndarray | None:
        """The actual gimbal rates of envs ``rows`` with gimbal dynamics (a state), else None."""
        return self.gimbal_rate[rows] if self.gimbal_dynamics else None

    # -- step --------------------------------------------------------------

    def actuate(self, actions: np.ndarray, steps: np.ndarray) -> np.ndarray:
        """The normalized rates the gimbals follow this interval ``(N, 4)`` from the commanded
        normalized ``actions``, for the intervals ``steps`` (1 for the first)."""
        a = self.actuator
        dt = self.config.dt
        out = actions
        if a and a.shapes_command:
            max_rate = self.config.cluster.max_gimbal_rate
            k = np.clip(steps - 1, 0, self.rate_noise.shape[1] - 1)
            cmd = np.clip(actions, -1.0, 1.0) + self.rate_noise[np.arange(self.n), k] / max_rate
            prev = self.applied
            if a.lag_time_constant > 0:
                cmd = prev + (1.0 - math.exp(-dt / a.lag_time_constant)) * (cmd - prev)
            if a.max_gimbal_acceleration > 0:
                step = a.max_gimbal_acceleration * dt / max_rate
                cmd = prev + np.clip(cmd - prev, -step, step)
            out = np.clip(cmd, -1.0, 1.0)
        if self.fault:
            stuck = (self.fault_gimbal >= 0) & (steps - 1 >= self.fault_step)
            if stuck.any():
                out = np.array(out, dtype=np.float64)
                out[stuck, self.fault_gimbal[stuck]] = 0.0
        return out

    def commit(
        self, applied: np.ndarray, keep: np.ndarray | None = None, y: np.ndarray | None = None
    ) -> None:
        """Remember the rates applied this step (the lag's and limit's previous rates) and,
        with gimbal dynamics, the actual gimbal rates at its end (from the kernel output
        ``y``)."""
        if self.gimbal_dynamics and y is not None:
            rates = y[:, L.RATES]
            self.gimbal_rate = rates.copy() if keep is None else np.where(
                keep[:, None], rates, self.gimbal_rate)  # fmt: skip
        if self.actuator:
            if keep is None:
                self.applied = np.array(applied, dtype=np.float64)
            else:
                self.applied = np.where(keep[:, None], applied, self.applied)

    def torque(self, x: np.ndarray) -> np.ndarray | None:
        """The disturbance torque (N m, body axes) at states ``x`` ``(N, 11)``, or None."""
        d = self.disturbance
        if not d:
            return None
        tau = self.torque_const.copy()
        if d.gravity_gradient_rate > 0:
            r = np.einsum("nij,nj->ni", physics.dcm(x[:, L.Q]), self.nadir)
            inertia = (self.inertia if self.uncertainty else
                       np.broadcast_to(self.config.spacecraft.inertia, (self.n, 3, 3)))  # fmt: skip
            ir = np.einsum("nij,nj->ni", inertia, r)
            tau += 3.0 * d.gravity_gradient_rate**2 * np.cross(r, ir)
        return tau

    def sense(
        self, y: np.ndarray, obs: np.ndarray, steps: np.ndarray, rows: Any = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """``(y_measured, obs_measured)``: the kernel output and observation of envs ``rows``
        (default all) with the measured error quaternion, error angle and body rate; the
        arrays given are not modified (the truth stays in ``y``)."""
        if not self.sensing:
            return y, obs
        rows = np.arange(self.n) if rows is None else rows
        k = np.clip(np.asarray(steps), 0, self.noise.shape[1] - 1)
        z = self.noise[rows, k]
        # measured attitude q (x) dq: the error conj(q_m) (x) q_t = conj(dq) (x) e
        dq = _small_rotation(self.att_bias[rows] + z[:, :3])
        e = physics.quaternion_multiply(physics.quaternion_conjugate(dq), y[:, L.ERR_Q])
        e = np.where(e[:, :1] < 0, -e, e)
        w = y[:, L.OMEGA] + self.rate_bias[rows] + z[:, 3:]
        ym = y.copy()
        ym[:, L.ERR_Q] = e
        ym[:, L.ERR_ANGLE] = 2.0 * np.arctan2(np.linalg.norm(e[:, 1:], axis=1), e[:, 0])
        ym[:, L.OMEGA] = w
        om = obs.copy()
        om[:, L.OBS.error_quaternion] = e
        bound = self.config.omega_bound
        om[:, L.OBS.omega] = np.clip(w, -bound, bound)
        return ym, om

    @property
    def kernel_only(self) -> bool:
        """True when every active feature acts in the kernel alone (the drawn model,
        misalignment, gimbal dynamics without command shaping): a step is then the
        nominal one with this model, and the single env takes its fast path."""
        a = self.actuator
        return (
            self.sensing is None
            and self.disturbance is None
            and self.fault is None
            and (a is None or not a.shapes_command)
        )

    def info(self, idx: Any = slice(None)) -> dict[str, Any]:
        """What was drawn for envs ``idx`` (``info["task"]``), as new arrays."""
        if isinstance(idx, slice) and idx == slice(None):
            # every env (the single env asks each step): computed once per draw, copied
            if self._info is None:
                self._info = self._drawn(idx)
            return {k: v.copy() for k, v in self._info.items()}
        return self._drawn(idx)

    def _drawn(self, idx: Any) -> dict[str, Any]:
        out: dict[str, Any] = {}
        if self.uncertainty:
            out["inertia"] = self.inertia[idx].copy()
            out["wheel_momentum"] = self.wheel_momentum[idx].copy()
            out["pyramid_angle_deg"] = np.degrees(self.pyramid_angle[idx])
            if self.tilted:
                out["misalignment_deg"] = np.degrees(self.rotvec[idx])
        if self.sensing:
            out["attitude_bias_deg"] = np.degrees(np.linalg.norm(self.att_bias[idx], axis=-1))
            out["rate_bias"] = self.rate_bias[idx].copy()
        if self.disturbance:
            out["constant_torque"] = self.torque_const[idx].copy()
            out["nadir_inertial"] = self.nadir[idx].copy()
        if self.fault:
            g = self.fault_gimbal[idx].copy()
            out["fault_gimbal"] = g
            out["fault_time"] = np.where(g >= 0, self.fault_step[idx] * self.config.dt, np.nan)
        return out

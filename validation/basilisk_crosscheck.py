"""Cross-check of our CMG dynamics against Basilisk's ``vscmgStateEffector``.

Basilisk (AVS Lab) models variable-speed CMGs with their own gimbal and wheel
states, driven by gimbal and wheel motor torques. Configured as constant-speed
single-gimbal CMGs it reproduces Eq. (3) (balanced wheels, isotropic wheel and
gimbal inertias so the cluster inertia does not change with gimbal angle,
``IW1 * Omega = h``, hub plus CMGs = the ASTREX inertia). A gimbal servo computes
the gimbal torques that make Basilisk's gimbals follow a smooth rate profile; then
*Basilisk's own recorded gimbal history* (a quintic spline through its gimbal
angles, differentiated for the rates) drives

* the reference: ``scipy.integrate.solve_ivp`` (DOP853, tight tolerances) on
  Eq. (14) and Eq. (12) written with :mod:`cmg_gym.physics`, and
* the product: ``CMGSlew-v0`` itself (its numba RK4 kernel), which holds the
  gimbal rates constant over each control interval (zero-order hold),

and attitude, body rate and total inertial momentum are compared over the run.

The paper's model has no gimbal inertia; Basilisk's gimbals need some (their
acceleration is torque over inertia). It is made small (``GIMBAL_INERTIA``) and the
reference can also carry its momentum exactly (``gimbal_inertia=...``), so its
effect on the comparison is measured rather than assumed.

The env's own gimbal dynamics (``actuator={"gimbal_inertia": ...}``: the gimbal rates a
state, reached through a rate loop whose motor torque may saturate) are checked the other
way round: the same gimbal inertia, the same rate loop as Basilisk's gimbal torque (a
:class:`GimbalMotor`, with and without a torque limit) and the same commanded rates (the
profile's, held over each command interval), so both simulate the same closed loop and
only their integration differs (:func:`crosscheck_gimbal_dynamics`).

Run ``python -m validation.basilisk_crosscheck [--json PATH]`` for the comparison table.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from importlib.metadata import version
from typing import Any

import numpy as np
from scipy.integrate import solve_ivp
from scipy.interpolate import make_interp_spline

from cmg_gym import physics
from cmg_gym.params import CMGCluster, Maneuver, Spacecraft

WHEEL_INERTIA = 1e-5
"""IW1 = IW2 = IW3 (kg m^2). Tiny, so the wheel speed needed for ``h`` is huge and
the wheel's own response to body rate, ``IW1 * d(omega_s)``, is negligible: with no
spin-motor torque Basilisk keeps the wheel's inertial spin ``Omega + omega_s``
constant, so ``h`` changes by ``IW1 * (omega_s(t) - omega_s(0))`` (< 2e-6 N m s here)."""

GIMBAL_INERTIA = 0.03
"""IV3 = IG3 + IW3 (kg m^2): moment of inertia of gimbal plus wheel about the gimbal axis.
It sets the gimbal nutation frequency ``~h / sqrt(IV3 * I)`` (~30 rad/s), hence
``BASILISK_STEP``, and the gimbal momentum ``IV3 * sigma_dot`` that Eq. (14) leaves out."""

BASILISK_STEP = 0.005
"""Basilisk's integration and gimbal-torque update step (s); halving it from 0.01 s cuts
the remaining difference to the reference ~30-fold, so this is Basilisk's RK4 error."""

ANGLE_GAIN = 0.5
"""1/s: the servo's pull of the gimbal angles back onto the profile's."""

DURATION = 150.0
"""Length of every case (s): the paper's maneuver time."""


MOTOR_BANDWIDTH = 20.0
"""rad/s: the gimbal rate loop of the gimbal-dynamics cross-check (x the env's substep of
0.025 s: 0.5, well inside RK4's range; x Basilisk's step: 0.1)."""

MOTOR_TORQUE_LIMIT = 4.0
"""N m: the saturating motor's limit. The gyroscopic load ``h gt . omega`` reaches ~10 N m
in the cases, so the motor saturates in the fast parts of the runs."""

MOTOR_DT = 0.05
"""s: the command interval (the env's dt) of the gimbal-dynamics cross-check."""


@dataclass(frozen=True)
class GimbalMotor:
    """The rate loop of ``actuator={"gimbal_inertia": ..., "rate_loop_bandwidth":
    bandwidth, "max_gimbal_torque": max_torque}`` (0: no limit), driven by commands held
    over ``dt``: the profile's rate at each interval's middle."""

    bandwidth: float = MOTOR_BANDWIDTH
    max_torque: float = 0.0
    dt: float = MOTOR_DT

    def commands(self, profile: Any, duration: float) -> np.ndarray:
        """Commanded rates (rad/s), one row per interval ``(n, 4)``."""
        n = int(round(duration / self.dt))
        return np.asarray(profile.gimbal_rates((np.arange(n) + 0.5) * self.dt), dtype=np.float64)


MOTORS = (GimbalMotor(), GimbalMotor(max_torque=MOTOR_TORQUE_LIMIT))
"""The gimbal-dynamics cross-check's motors: unlimited and saturating."""


# ---------------------------------------------------------------------------
# Cases: a gimbal-rate profile and an initial state
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Sinusoids:
    """Gimbal rates ``sigma_dot_i(t) = a_i sin(2 pi t / T_i + phi_i)`` (rad/s), angles from 0."""

    amplitude: tuple[float, float, float, float]
    period: tuple[float, float, float, float]
    phase: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)

    def gimbal_rates(self, t: np.ndarray | float) -> np.ndarray:
        """Commanded rates (rad/s), ``(..., 4)``."""
        w = 2.0 * np.pi / np.asarray(self.period)
        return np.asarray(self.amplitude) * np.sin(np.asarray(t)[..., None] * w + self.phase)

    def gimbal_angles(self, t: np.ndarray | float) -> np.ndarray:
        """Integral of :meth:`gimbal_rates` from 0 (rad), ``(..., 4)``."""
        w = 2.0 * np.pi / np.asarray(self.period)
        a, p = np.asarray(self.amplitude), np.asarray(self.phase)
        return a / w * (np.cos(p) - np.cos(np.asarray(t)[..., None] * w + p))


@dataclass(frozen=True, eq=False)
class Case:
    """One cross-check run: a gimbal-rate profile from an initial state (scalar-first q).

    ``profile()`` returns an object with ``gimbal_rates(t)`` (rad/s) and
    ``gimbal_angles(t)`` (rad), ``(..., 4)`` for times ``t`` (s), as
    :class:`Sinusoids` and ``baselines.open_loop.OpenLoopSolution`` have.
    """

    name: str
    description: str
    profile: Callable[[], Any]
    quaternion: np.ndarray
    omega: np.ndarray = field(default_factory=lambda: np.zeros(3))
    duration: float = DURATION


def _paper_profile() -> Any:
    from baselines.open_loop import paper_solution

    return paper_solution()


_SINUSOIDS = Sinusoids(amplitude=(0.20, -0.15, 0.25, 0.10), period=(50.0, 75.0, 37.5, 30.0))

CASES: dict[str, Case] = {
    case.name: case
    for case in (
        Case(
            "sinusoids",
            "smooth sinusoidal gimbal rates from zero gimbal angles, at rest",
            lambda: _SINUSOIDS,
            Maneuver.paper().initial_attitude,
        ),
        Case(
            "paper_open_loop",
            "the paper's open-loop slew profile (baselines.open_loop.paper_solution)",
            _paper_profile,
            Maneuver.paper().initial_attitude,
        ),
        Case(
            "initial_rate",
            "the sinusoids from a nonzero initial body rate (total momentum != 0)",
            lambda: _SINUSOIDS,
            physics.euler321_to_quaternion(np.radians([20.0, 10.0, -15.0])),
            omega=np.array([0.01, -0.005, 0.008]),
        ),
    )
}


# ---------------------------------------------------------------------------
# Attitude conversions
# ---------------------------------------------------------------------------


def mrp_to_quaternion(mrp: np.ndarray) -> np.ndarray:
    """Modified Rodrigues parameters ``sigma_BN`` to our scalar-first ``q``, ``(..., 4)``.

    Both describe the body relative to the inertial frame with the same direction
    cosine matrix (inertial -> body components); the sign of ``q`` is the one with
    ``q0 >= 0`` (MRPs with ``|sigma| <= 1``).
    """
    s = np.asarray(mrp, dtype=np.float64)
    s2 = np.sum(s * s, axis=-1, keepdims=True)
    return np.concatenate([(1.0 - s2) / (1.0 + s2), 2.0 * s / (1.0 + s2)], axis=-1)


def quaternion_to_mrp(q: np.ndarray) -> np.ndarray:
    """Scalar-first ``q`` to the short-rotation MRPs (``|sigma| <= 1``), ``(..., 3)``."""
    q = np.asarray(q, dtype=np.float64)
    q = np.where(q[..., :1] < 0.0, -q, q)
    return q[..., 1:] / (1.0 + q[..., :1])


def continuous_sign(q: np.ndarray) -> np.ndarray:
    """Flip rows of a quaternion history ``(N, 4)`` so consecutive rows have a positive dot."""
    q = np.array(q, dtype=np.float64)
    for k in range(1, len(q)):
        if q[k] @ q[k - 1] < 0.0:
            q[k] = -q[k]
    return q


# ---------------------------------------------------------------------------
# Basilisk
# ---------------------------------------------------------------------------


def cmg_axes(pyramid_angle: float) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """``(gs0, gt0, gg)`` of each CMG: spin axis at zero gimbal angle, its derivative
    direction, and the gimbal axis ``gs0 x gt0``, so ``gs(gamma) = cos gamma gs0 +
    sin gamma gt0`` is CMG i's column of Eq. (3) with ``gamma = sigma``."""
    c, s = math.cos(pyramid_angle), math.sin(pyramid_angle)
    spin_and_transverse = (
        ((0.0, 1.0, 0.0), (-c, 0.0, s)),
        ((-1.0, 0.0, 0.0), (0.0, -c, s)),
        ((0.0, -1.0, 0.0), (c, 0.0, s)),
        ((1.0, 0.0, 0.0), (0.0, c, s)),
    )
    axes = []
    for gs0, gt0 in spin_and_transverse:
        gs0, gt0 = np.array(gs0), np.array(gt0)
        axes.append((gs0, gt0, np.cross(gs0, gt0)))
    return axes


@dataclass(frozen=True, eq=False)
class Trajectory:
    """A recorded run: times (s) and states, one row per sample."""

    time: np.ndarray
    quaternion: np.ndarray
    omega: np.ndarray
    gimbal_angles: np.ndarray
    gimbal_rates: np.ndarray
    total_momentum: np.ndarray
    """Total inertial angular momentum (N m s), as each simulator reports it."""
    wall_time: float
    extra: dict[str, Any] = field(default_factory=dict)
    """Simulator-specific records (Basilisk's wheel momentum, the solver's nfev)."""


def run_basilisk(
    case: Case,
    step: float = BASILISK_STEP,
    gimbal_inertia: float = GIMBAL_INERTIA,
    motor: GimbalMotor | None = None,
) -> Trajectory:
    """Simulate ``case`` in Basilisk: VSCMGs as constant-speed CMGs, gimbal torques from a servo.

    The servo (a Python module ahead of the effector in the task) sees the state at
    the start of each step and sets the gimbal torque held over it so the gimbal
    rate reaches the profile's at the end of the step (deadbeat), cancelling the
    gyroscopic reaction ``IW1 Omega omega_t`` with ``omega_t`` extrapolated to the
    step's middle; a weak angle term keeps the angles on the profile. Its errors do
    not enter the comparison: the recorded gimbal history is what drives our side.

    With a ``motor`` the servo is instead the env's rate loop on the motor's commands,
    from gimbals at rest: each step's torque takes the gimbal rate to where the loop
    ``v_dot = k (r - v)`` would (``r + (v - r) exp(-k step)``) with the same gyroscopic
    load fed forward, clipped to the motor's limit; Basilisk's own gimbal equation adds
    the body's ``-J gg . omega_dot`` as the env's does.
    """
    from Basilisk.architecture import messaging, sysModel
    from Basilisk.simulation import spacecraft as bsk_spacecraft
    from Basilisk.simulation import vscmgStateEffector
    from Basilisk.utilities import SimulationBaseClass, macros

    sc_params = Spacecraft()
    cl = CMGCluster()
    profile = case.profile()
    h = cl.wheel_momentum
    iw = WHEEL_INERTIA
    ig = gimbal_inertia - iw
    if ig <= 0.0:
        raise ValueError(
            f"gimbal_inertia: must exceed the wheel inertia {iw}, got {gimbal_inertia}"
        )
    axes = cmg_axes(cl.pyramid_angle)
    sigma0 = np.asarray(profile.gimbal_angles(0.0), dtype=np.float64)
    rate0 = np.asarray(profile.gimbal_rates(0.0), dtype=np.float64)
    if motor is not None:
        rate0 = np.zeros(4)
        commands = motor.commands(profile, case.duration)
        decay = math.exp(-motor.bandwidth * step)
        limit = motor.max_torque if motor.max_torque > 0 else math.inf
        saturated = np.zeros(4)
    n_steps = int(round(case.duration / step))

    sim = SimulationBaseClass.SimBaseClass()
    proc = sim.CreateNewProcess("crosscheck")
    step_ns = macros.sec2nano(step)
    proc.addTask(sim.CreateNewTask("dynamics", step_ns))

    sc = bsk_spacecraft.Spacecraft()
    sc.ModelTag = "astrex"
    sc.hub.mHub = 1000.0
    sc.hub.r_BcB_B = [[0.0], [0.0], [0.0]]
    # Isotropic CMG inertias are the same in every gimbal position: subtract them once.
    sc.hub.IHubPntBc_B = (sc_params.inertia - 4.0 * (iw + ig) * np.eye(3)).tolist()
    sc.hub.sigma_BNInit = quaternion_to_mrp(case.quaternion).reshape(3, 1).tolist()
    sc.hub.omega_BN_BInit = np.asarray(case.omega, dtype=np.float64).reshape(3, 1).tolist()

    effector = vscmgStateEffector.VSCMGStateEffector()
    effector.ModelTag = "cmgs"
    for i, (gs0, gt0, gg) in enumerate(axes):
        v = messaging.VSCMGConfigMsgPayload()
        v.VSCMGModel = vscmgStateEffector.vscmgBalancedWheels
        v.rGB_B = [[0.0], [0.0], [0.0]]
        v.gsHat0_B = gs0.reshape(3, 1).tolist()
        v.gtHat0_B = gt0.reshape(3, 1).tolist()
        v.ggHat_B = gg.reshape(3, 1).tolist()
        # Negative limits and friction ratios switch those models off.
        v.u_s_max = v.u_s_min = v.u_g_max = v.u_g_min = -1.0
        v.wheelLinearFrictionRatio = v.gimbalLinearFrictionRatio = -1.0
        v.u_s_f = v.u_g_f = 0.0
        v.Omega_max = v.gammaDot_max = -1.0
        v.IW1 = v.IW2 = v.IW3 = iw
        v.IG1 = v.IG2 = v.IG3 = ig
        v.massW = v.massG = 1.0
        v.Omega = h / iw
        v.gamma = float(sigma0[i])
        v.gammaDot = float(rate0[i])
        effector.AddVSCMG(v)
    sc.addStateEffector(effector)

    cmd_payload = messaging.VSCMGArrayTorqueMsgPayload()
    cmd_payload.wheelTorque = [0.0] * 4
    cmd_payload.gimbalTorque = [0.0] * 4
    cmd_msg = messaging.VSCMGArrayTorqueMsg().write(cmd_payload)
    effector.cmdsInMsg.subscribeTo(cmd_msg)

    gs0 = np.array([a[0] for a in axes])
    gt0 = np.array([a[1] for a in axes])
    gg = np.array([a[2] for a in axes])
    sc_log = sc.scStateOutMsg.recorder()
    # speedOutMsg is written before the spacecraft integrates: its sample at t_k holds
    # the gimbal state of t_{k-1}, hence the shift below.
    gimbal_log = effector.speedOutMsg.recorder()
    momentum_log = sc.logger("totRotAngMomPntC_N")
    states: dict[str, Any] = {}

    def read(name: str) -> np.ndarray:
        return np.asarray(states[name].getState(), dtype=np.float64).ravel()

    class GimbalServo(sysModel.SysModel):
        """Gimbal torques for the step ahead; runs before the effector reads them."""

        def __init__(self) -> None:
            super().__init__()
            self.payload = messaging.VSCMGArrayTorqueMsgPayload()
            self.payload.wheelTorque = [0.0] * 4
            self.wall_time = 0.0

        def UpdateState(self, now_ns: int) -> None:  # noqa: N802 (Basilisk's name)
            # The spacecraft has integrated to the previous step; it integrates to
            # ``now`` after this module, with the torque written here.
            start = time.perf_counter()
            t_end = now_ns * 1e-9
            t_start = max(t_end - step, 0.0)
            gamma, gamma_dot = read("gamma"), read("gamma_dot")
            wheel = read("wheel")
            sc_state = sc.scStateOutMsg.read()
            omega = np.asarray(sc_state.omega_BN_B)
            omega_dot = np.asarray(sc_state.omegaDot_BN_B)
            sg, cg = np.sin(gamma), np.cos(gamma)
            gs = cg[:, None] * gs0 + sg[:, None] * gt0
            gt = -sg[:, None] * gs0 + cg[:, None] * gt0
            # omega_t at the step's middle: d(gt . omega)/dt = gt . omega_dot - gamma_dot omega_s
            omega_t = gt @ omega + 0.5 * step * (gt @ omega_dot - gamma_dot * (gs @ omega))
            # Basilisk's gimbal equation (balanced wheels, IV1 = IV2):
            # IV3 gamma_ddot = u_g + IW1 Omega omega_t - IV3 gg . omega_dot
            if motor is None:
                target = np.asarray(profile.gimbal_rates(t_end)) + ANGLE_GAIN * (
                    np.asarray(profile.gimbal_angles(t_start)) - gamma
                )
                torque = (
                    gimbal_inertia * (target - gamma_dot) / step
                    - iw * wheel * omega_t
                    + gimbal_inertia * (gg @ omega_dot)
                )
            else:
                r = commands[min(int(t_start / motor.dt + 1e-9), len(commands) - 1)]
                target = r + (gamma_dot - r) * decay
                demand = gimbal_inertia * (target - gamma_dot) / step - iw * wheel * omega_t
                torque = np.clip(demand, -limit, limit)
                saturated[:] += np.abs(demand) > limit
            self.payload.gimbalTorque = torque.tolist()
            cmd_msg.write(self.payload, now_ns)
            self.wall_time += time.perf_counter() - start

    servo = GimbalServo()
    servo.ModelTag = "gimbal_servo"
    for model in (servo, effector, sc, sc_log, gimbal_log, momentum_log):
        sim.AddModelToTask("dynamics", model)

    t0 = time.perf_counter()
    sim.InitializeSimulation()
    for name in ("gamma", "gamma_dot", "wheel"):
        attr = {"gamma": "Gammas", "gamma_dot": "GammaDots", "wheel": "Omegas"}[name]
        states[name] = sc.dynManager.getStateObject(getattr(effector, f"nameOfVSCMG{attr}State"))
    sim.ConfigureStopTime(n_steps * step_ns)
    sim.ExecuteSimulation()
    wall = time.perf_counter() - t0

    t = sc_log.times() * 1e-9
    last = [read(name) for name in ("gamma", "gamma_dot", "wheel")]
    gamma = np.vstack([np.asarray(gimbal_log.gimbalAngles)[1:, :4], last[0]])
    gamma_dot = np.vstack([np.asarray(gimbal_log.gimbalRates)[1:, :4], last[1]])
    wheel = np.vstack([np.asarray(gimbal_log.wheelSpeeds)[1:, :4], last[2]])
    return Trajectory(
        time=t,
        quaternion=continuous_sign(mrp_to_quaternion(np.asarray(sc_log.sigma_BN))),
        omega=np.asarray(sc_log.omega_BN_B),
        gimbal_angles=gamma,
        gimbal_rates=gamma_dot,
        total_momentum=np.asarray(momentum_log.totRotAngMomPntC_N),
        wall_time=wall,
        extra={
            "wheel_momentum": iw * wheel,
            "servo_wall_time": servo.wall_time,
            "rate_tracking_error": gamma_dot - profile.gimbal_rates(t),
            "saturated_fraction": None if motor is None else float(saturated.sum() / (4 * n_steps)),
        },
    )


# ---------------------------------------------------------------------------
# Our side
# ---------------------------------------------------------------------------


class GimbalHistory:
    """Quintic interpolating spline of recorded gimbal angles; its derivatives give the
    rates and accelerations.

    It passes through every ``knot_spacing`` seconds of the record. Basilisk's
    gimbal torque is constant over each of its steps, so its gimbal rate carries a
    ripple of ~1e-3 rad/s at the step frequency, and its acceleration jumps at every
    step. In the angles that ripple is ~1e-8 rad: the spline passes over it (within
    1e-8 rad of every recorded angle), and being C4 it leaves a forcing smooth
    enough for the adaptive reference integrator, which a cubic spline (jumps in
    the third derivative at every knot) is not: DOP853 then needs 9x the function
    evaluations and conserves momentum 3000x worse.
    """

    def __init__(self, t: np.ndarray, angles: np.ndarray, knot_spacing: float = 0.1) -> None:
        stride = max(1, int(round(knot_spacing / float(np.median(np.diff(t))))))
        idx = np.arange(0, len(t), stride)
        if idx[-1] != len(t) - 1:
            idx = np.append(idx, len(t) - 1)
        self._spline = make_interp_spline(t[idx], angles[idx], k=5, axis=0)
        self._rate = self._spline.derivative()
        self._acceleration = self._spline.derivative(2)

    def angles(self, t: np.ndarray | float) -> np.ndarray:
        """sigma(t) (rad)."""
        return self._spline(t)

    def rates(self, t: np.ndarray | float) -> np.ndarray:
        """sigma_dot(t) (rad/s)."""
        return self._rate(t)

    def accelerations(self, t: np.ndarray | float) -> np.ndarray:
        """sigma_ddot(t) (rad/s^2)."""
        return self._acceleration(t)


def run_reference(
    case: Case,
    history: GimbalHistory,
    t_eval: np.ndarray,
    gimbal_inertia: float = 0.0,
    rtol: float = 1e-12,
) -> Trajectory:
    """Integrate Eq. (14) and Eq. (12) along ``history`` with ``solve_ivp`` (DOP853).

    With ``gimbal_inertia`` J > 0 the gimbal momentum ``J sigma_dot_i gg_i`` joins the
    CMG momentum and ``J sigma_ddot_i gg_i`` its rate, which is exactly Basilisk's
    balanced-wheel model with isotropic inertias; 0 is the paper's (and the env's) model.
    """
    sc, cl = Spacecraft(), CMGCluster()
    inertia, inertia_inv = sc.inertia, sc.inertia_inv
    gg = np.array([a[2] for a in cmg_axes(cl.pyramid_angle)]).T

    def rhs(t: float, y: np.ndarray) -> np.ndarray:
        q, omega = y[:4], y[4:]
        sigma, sigma_dot = history.angles(t), history.rates(t)
        cmg_h = physics.cmg_momentum(sigma, cl)  # Eq. 3
        torque = physics.cmg_jacobian(sigma, cl) @ sigma_dot  # Eq. 4
        if gimbal_inertia:
            cmg_h = cmg_h + gimbal_inertia * (gg @ sigma_dot)
            torque = torque + gimbal_inertia * (gg @ history.accelerations(t))
        omega_dot = physics.body_acceleration(omega, cmg_h, torque, inertia, inertia_inv)  # Eq. 14
        return np.concatenate([physics.quaternion_rate(q, omega), omega_dot])  # Eq. 12

    y0 = np.concatenate([case.quaternion, case.omega])
    t0 = time.perf_counter()
    sol = solve_ivp(
        rhs,
        (t_eval[0], t_eval[-1]),
        y0,
        method="DOP853",
        t_eval=t_eval,
        rtol=rtol,
        atol=rtol * 1e-2,
    )
    wall = time.perf_counter() - t0
    if not sol.success:
        raise RuntimeError(f"reference integration failed: {sol.message}")
    q = sol.y[:4].T
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    omega = sol.y[4:].T
    sigma, sigma_dot = history.angles(t_eval), history.rates(t_eval)
    cmg_h = physics.cmg_momentum(sigma, cl)
    if gimbal_inertia:
        cmg_h = cmg_h + gimbal_inertia * sigma_dot @ gg.T
    return Trajectory(
        time=t_eval,
        quaternion=q,
        omega=omega,
        gimbal_angles=sigma,
        gimbal_rates=sigma_dot,
        total_momentum=physics.total_momentum_inertial(q, omega, cmg_h, inertia),
        wall_time=wall,
        extra={"nfev": sol.nfev},
    )


def run_env(
    case: Case,
    history: GimbalHistory | None,
    dt: float,
    substeps: int = 2,
    motor: GimbalMotor | None = None,
    gimbal_inertia: float = GIMBAL_INERTIA,
) -> Trajectory:
    """Run ``CMGSlew-v0`` along ``history``: each interval's action is the rate that
    takes the gimbals from the history's angle at its start to the one at its end,
    the env's zero-order hold of the history's smooth rates.

    With a ``motor`` (and no history) the env has gimbal dynamics instead (``actuator``
    with ``gimbal_inertia`` and the motor's loop) and the actions are the motor's
    commands, from gimbals at rest."""
    import gymnasium as gym

    import cmg_gym  # noqa: F401 (registers CMGSlew-v0)

    sc, cl = Spacecraft(), CMGCluster()
    n = int(round(case.duration / dt))
    if abs(n * dt - case.duration) > 1e-9 * case.duration:
        raise ValueError(f"dt: must divide the duration {case.duration} s, got {dt}")
    kwargs: dict[str, Any] = {}
    t = np.arange(n + 1) * dt
    if motor is None:
        assert history is not None
        sigma = history.angles(t)
        actions = np.diff(sigma, axis=0) / dt / cl.max_gimbal_rate
    else:
        if abs(motor.dt - dt) > 1e-12:
            raise ValueError(f"dt: must be the motor's command interval {motor.dt} s, got {dt}")
        profile = case.profile()
        sigma = np.asarray(profile.gimbal_angles(t), dtype=np.float64)
        actions = motor.commands(profile, case.duration) / cl.max_gimbal_rate
        kwargs["actuator"] = {"gimbal_inertia": gimbal_inertia,
                              "rate_loop_bandwidth": motor.bandwidth,
                              "max_gimbal_torque": motor.max_torque}  # fmt: skip
    env = gym.make("CMGSlew-v0", dt=dt, substeps=substeps, horizon=case.duration, spacecraft=sc,
                   cluster=cl, **kwargs)  # fmt: skip
    if np.abs(actions).max() > 1.0:
        raise ValueError("history: gimbal rates exceed the cluster's max_gimbal_rate")
    # One untimed step first: numba loads or compiles the kernel on first use.
    env.reset()
    env.step(actions[0])
    t0 = time.perf_counter()
    _, info = env.reset(
        options={
            "quaternion": case.quaternion,
            "omega": case.omega,
            "gimbal_angles": sigma[0],
            "target_quaternion": case.quaternion,
        }
    )
    infos = [info]
    for a in actions:
        infos.append(env.step(a)[4])
    wall = time.perf_counter() - t0
    env.close()
    return Trajectory(
        time=t,
        quaternion=continuous_sign(np.array([i["quaternion"] for i in infos])),
        omega=np.array([i["omega"] for i in infos]),
        gimbal_angles=np.array([i["gimbal_angles"] for i in infos]),
        gimbal_rates=np.array([i["gimbal_rates"] for i in infos]),
        total_momentum=np.array([i["total_momentum_inertial"] for i in infos]),
        wall_time=wall,
    )


# ---------------------------------------------------------------------------
# Comparison
# ---------------------------------------------------------------------------

SAMPLE_INTERVAL = 0.5
"""Spacing (s) of the comparison samples: a multiple of every env dt compared."""

ENV_DTS = (0.05, 0.5)
"""Control intervals (s) at which the env is compared: fine, and the env's default."""

RK4_CHECK_SUBSTEPS = 64
"""Substeps of the env run that isolates the RK4 error of the default 2 substeps."""


def rotation_angle(q: np.ndarray, q_other: np.ndarray) -> np.ndarray:
    """Angle (rad) of the rotation between two attitudes, accurate down to 1e-16 rad
    (``2 atan2(|v|, |s|)`` of the error quaternion; ``2 acos`` resolves only ~1e-8)."""
    e = physics.error_quaternion(q, q_other)
    return 2.0 * np.arctan2(np.linalg.norm(e[..., 1:], axis=-1), np.abs(e[..., 0]))


def errors(a: Trajectory, b: Trajectory) -> dict[str, float]:
    """Attitude (deg) and body-rate (rad/s) differences of two runs on the same samples."""
    if a.time.shape != b.time.shape or np.abs(a.time - b.time).max() > 1e-9:
        raise ValueError("errors: the two trajectories must share their sample times")
    angle = np.degrees(rotation_angle(a.quaternion, b.quaternion))
    rate = np.linalg.norm(a.omega - b.omega, axis=-1)
    return {
        "attitude_error_final_deg": float(angle[-1]),
        "attitude_error_max_deg": float(angle.max()),
        "body_rate_error_final": float(rate[-1]),
        "body_rate_error_max": float(rate.max()),
    }


def momentum_drift(trajectory: Trajectory, wheel_momentum: float) -> float:
    """Largest ``|H(t) - H(0)|`` over the run, as a fraction of one wheel's momentum."""
    h = trajectory.total_momentum
    return float(np.linalg.norm(h - h[0], axis=-1).max() / wheel_momentum)


def subsample(trajectory: Trajectory, t: np.ndarray) -> Trajectory:
    """The rows of ``trajectory`` at times ``t`` (which must be among its samples)."""
    idx = np.searchsorted(trajectory.time, t - 1e-9)
    if np.abs(trajectory.time[idx] - t).max() > 1e-9:
        raise ValueError("subsample: requested times are not samples of the trajectory")
    return Trajectory(
        time=trajectory.time[idx],
        quaternion=trajectory.quaternion[idx],
        omega=trajectory.omega[idx],
        gimbal_angles=trajectory.gimbal_angles[idx],
        gimbal_rates=trajectory.gimbal_rates[idx],
        total_momentum=trajectory.total_momentum[idx],
        wall_time=trajectory.wall_time,
        extra=trajectory.extra,
    )


@dataclass(frozen=True, eq=False)
class CrossCheck:
    """Every run of one case, on the common samples, and the numbers compared."""

    case: Case
    basilisk: Trajectory
    reference: Trajectory
    """Eq. (14) with the gimbal momentum, Basilisk's exact model (``GIMBAL_INERTIA``)."""
    paper_model: Trajectory
    """Eq. (14) as in the paper and the env: no gimbal inertia."""
    env: dict[float, Trajectory]
    summary: dict[str, Any]


def crosscheck(
    case: Case,
    basilisk_step: float = BASILISK_STEP,
    env_dts: Sequence[float] = ENV_DTS,
    rtol: float = 1e-12,
) -> CrossCheck:
    """Run ``case`` in Basilisk, then the reference and the env along Basilisk's gimbals."""
    cluster = CMGCluster()
    h = cluster.wheel_momentum
    bsk_full = run_basilisk(case, step=basilisk_step)
    history = GimbalHistory(bsk_full.time, bsk_full.gimbal_angles)
    t = np.arange(int(round(case.duration / SAMPLE_INTERVAL)) + 1) * SAMPLE_INTERVAL
    bsk = subsample(bsk_full, t)
    reference = run_reference(case, history, t, gimbal_inertia=GIMBAL_INERTIA, rtol=rtol)
    paper_model = run_reference(case, history, t, gimbal_inertia=0.0, rtol=rtol)
    env_full = {dt: run_env(case, history, dt) for dt in env_dts}
    env = {dt: subsample(run, t) for dt, run in env_full.items()}

    comparisons = [
        {"simulator": "reference", "against": "basilisk", **errors(reference, bsk)},
        {"simulator": "paper_model", "against": "basilisk", **errors(paper_model, bsk)},
    ]
    for dt, run in env.items():
        comparisons.append(
            {"simulator": "env", "dt_s": dt, "against": "basilisk", **errors(run, bsk)}
        )
    for dt, run in env.items():
        comparisons.append(
            {"simulator": "env", "dt_s": dt, "against": "paper_model", **errors(run, paper_model)}
        )
    # The env's own integration error: the same held rates in 2 and in 64 RK4 substeps.
    for dt, run in env.items():
        fine = subsample(run_env(case, history, dt, substeps=RK4_CHECK_SUBSTEPS), t)
        comparisons.append(
            {"simulator": "env", "dt_s": dt, "against": "env_fine_substeps", **errors(run, fine)}
        )
    duration = case.duration
    servo = bsk_full.extra["servo_wall_time"]
    bsk_dynamics = bsk_full.wall_time - servo
    simulators: list[dict[str, Any]] = [
        {
            "simulator": "basilisk",
            "step_s": basilisk_step,
            "wall_s_per_sim_s": bsk_full.wall_time / duration,
            "servo_wall_s_per_sim_s": servo / duration,
            "momentum_drift_per_h": momentum_drift(bsk_full, h),
        }
    ]
    for name, run in (("reference", reference), ("paper_model", paper_model)):
        simulators.append(
            {
                "simulator": name,
                "rtol": rtol,
                "function_evaluations": int(run.extra["nfev"]),
                "wall_s_per_sim_s": run.wall_time / duration,
                "momentum_drift_per_h": momentum_drift(run, h),
            }
        )
    for dt, run in env_full.items():
        simulators.append(
            {
                "simulator": "env",
                "dt_s": dt,
                "substeps": 2,
                "wall_s_per_sim_s": run.wall_time / duration,
                "momentum_drift_per_h": momentum_drift(run, h),
                "basilisk_wall_ratio": bsk_dynamics / run.wall_time,
            }
        )
    summary = {
        "case": case.name,
        "description": case.description,
        "duration_s": duration,
        "gimbal_inertia": GIMBAL_INERTIA,
        "wheel_inertia": WHEEL_INERTIA,
        "comparisons": comparisons,
        "simulators": simulators,
        "wheel_momentum_error_max_per_h": float(
            np.abs(bsk_full.extra["wheel_momentum"] - h).max() / h
        ),
        "gimbal_rate_max": float(np.abs(bsk_full.gimbal_rates).max()),
        "gimbal_rate_tracking_error_max": float(
            np.abs(bsk_full.extra["rate_tracking_error"]).max()
        ),
    }
    return CrossCheck(case, bsk, reference, paper_model, env, summary)


MOTOR_BASILISK_STEPS = (0.002, 0.001)
"""Basilisk's steps (s) in the gimbal-dynamics cross-check. Its servo holds the motor torque
over each step while the env's motor acts continuously, and with ``h / J_g`` = 18000 rad/s^2
per N m s the load's change within a step moves the gimbal: their difference falls as the
step squared (measured: 2.8e-3, 7.3e-4, 1.9e-4 rad of gimbal angle after 10 s at 5, 2.5,
1.25 ms), so the comparison is with Basilisk's Richardson limit of the two steps."""


def richardson(coarse: Trajectory, fine: Trajectory) -> Trajectory:
    """The step -> 0 limit ``(4 fine - coarse) / 3`` of two runs whose error falls as the step
    squared (the fine step half the coarse), on the coarse run's samples."""
    fine = subsample(fine, coarse.time)

    def limit(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return (4.0 * b - a) / 3.0

    q = limit(coarse.quaternion, fine.quaternion)
    return Trajectory(
        time=coarse.time,
        quaternion=q / np.linalg.norm(q, axis=-1, keepdims=True),
        omega=limit(coarse.omega, fine.omega),
        gimbal_angles=limit(coarse.gimbal_angles, fine.gimbal_angles),
        gimbal_rates=limit(coarse.gimbal_rates, fine.gimbal_rates),
        total_momentum=limit(coarse.total_momentum, fine.total_momentum),
        wall_time=coarse.wall_time + fine.wall_time,
        extra=fine.extra,
    )


def crosscheck_gimbal_dynamics(
    case: Case,
    motor: GimbalMotor,
    basilisk_steps: tuple[float, float] = MOTOR_BASILISK_STEPS,
    gimbal_inertia: float = GIMBAL_INERTIA,
) -> dict[str, Any]:
    """``case``'s profile as commands to the same gimbal rate loop in Basilisk and in the
    env with gimbal dynamics (dt ``motor.dt``, 2 substeps); the differences on the common
    samples (the gimbals' included) to Basilisk at each of ``basilisk_steps`` and to their
    Richardson limit (``basilisk`` rows), and how often Basilisk's motors saturated."""
    t = np.arange(int(round(case.duration / SAMPLE_INTERVAL)) + 1) * SAMPLE_INTERVAL
    runs = [run_basilisk(case, step=step, gimbal_inertia=gimbal_inertia, motor=motor)
            for step in basilisk_steps]  # fmt: skip
    bsk = richardson(*(subsample(run, t) for run in runs))
    env_full = run_env(case, None, motor.dt, motor=motor, gimbal_inertia=gimbal_inertia)
    env = subsample(env_full, t)
    h = CMGCluster().wheel_momentum

    def gimbal_errors(a: Trajectory, b: Trajectory) -> dict[str, float]:
        return {
            **errors(a, b),
            "gimbal_angle_error_max": float(np.abs(a.gimbal_angles - b.gimbal_angles).max()),
            "gimbal_rate_error_max": float(np.abs(a.gimbal_rates - b.gimbal_rates).max()),
        }

    return {
        "case": case.name,
        "gimbal_inertia": gimbal_inertia,
        "bandwidth": motor.bandwidth,
        "max_gimbal_torque": motor.max_torque,
        "dt_s": motor.dt,
        "basilisk_steps_s": list(basilisk_steps),
        **gimbal_errors(env, bsk),
        "per_step": [
            {"step_s": step, **gimbal_errors(env, subsample(run, t))}
            for step, run in zip(basilisk_steps, runs, strict=True)
        ],
        "saturated_fraction": runs[-1].extra["saturated_fraction"],
        "momentum_drift_per_h_env": momentum_drift(env_full, h),
        "momentum_drift_per_h_basilisk": momentum_drift(runs[-1], h),
        "gimbal_rate_max": float(np.abs(runs[-1].gimbal_rates).max()),
    }


def format_gimbal_table(rows: Sequence[dict[str, Any]]) -> str:
    """The human summary of :func:`crosscheck_gimbal_dynamics`' rows."""
    r0 = rows[0]
    steps = " and ".join(f"{1e3 * s:g}" for s in r0["basilisk_steps_s"])
    lines = [
        f"CMGSlew-v0 with gimbal dynamics (J_g {r0['gimbal_inertia']:g} kg m^2, rate loop "
        f"{r0['bandwidth']:g} rad/s, dt {r0['dt_s']:g} s) vs Basilisk on the same commands "
        f"(steps {steps} ms, and their Richardson limit)",
        f"  {'case':16s} {'limit':>6s} {'sat.':>6s} {'Basilisk':>9s} {'att final':>10s}"
        f" {'att max':>9s} {'rate final':>10s} {'rate max':>9s} {'gimbal':>8s} {'gim.rate':>8s}",
        f"  {'':16s} {'(N m)':>6s} {'':>6s} {'':>9s} {'(deg)':>10s} {'(deg)':>9s} {'(rad/s)':>10s}"
        f" {'(rad/s)':>9s} {'(rad)':>8s} {'(rad/s)':>8s}",
    ]
    for r in rows:
        limit = f"{r['max_gimbal_torque']:g}" if r["max_gimbal_torque"] > 0 else "none"
        for label, c in [*((f"{1e3 * p['step_s']:g} ms", p) for p in r["per_step"]),
                         ("limit", r)]:  # fmt: skip
            lines.append(
                f"  {r['case']:16s} {limit:>6s} {r['saturated_fraction']:6.1%} {label:>9s} "
                f"{c['attitude_error_final_deg']:10.2e} {c['attitude_error_max_deg']:9.2e} "
                f"{c['body_rate_error_final']:10.2e} {c['body_rate_error_max']:9.2e} "
                f"{c['gimbal_angle_error_max']:8.1e} {c['gimbal_rate_error_max']:8.1e}"
            )
    return "\n".join(lines)


# ---------------------------------------------------------------------------
# Command line
# ---------------------------------------------------------------------------

_LABELS = {
    ("reference", "basilisk"): "reference (Eq. 14 + gimbal momentum) vs Basilisk",
    ("paper_model", "basilisk"): "paper model (Eq. 14) vs Basilisk",
    ("env", "basilisk"): "CMGSlew-v0, dt {dt:g} s vs Basilisk",
    ("env", "paper_model"): "CMGSlew-v0, dt {dt:g} s vs paper model (ZOH)",
    ("env", "env_fine_substeps"): "CMGSlew-v0, dt {dt:g} s: 2 vs 64 substeps (RK4)",
}


def format_table(summaries: Sequence[dict[str, Any]]) -> str:
    """The human summary: one block per case, errors then wall times and drifts."""
    lines = []
    for s in summaries:
        lines.append(f"{s['case']}: {s['description']} ({s['duration_s']:g} s)")
        lines.append(
            f"  {'comparison':52s} {'att final':>10s} {'att max':>10s} {'rate final':>11s}"
            f" {'rate max':>10s}"
        )
        lines.append(f"  {'':52s} {'(deg)':>10s} {'(deg)':>10s} {'(rad/s)':>11s} {'(rad/s)':>10s}")
        for c in s["comparisons"]:
            label = _LABELS[(c["simulator"], c["against"])].format(dt=c.get("dt_s", 0.0))
            lines.append(
                f"  {label:52s} {c['attitude_error_final_deg']:10.2e} "
                f"{c['attitude_error_max_deg']:10.2e} {c['body_rate_error_final']:11.2e} "
                f"{c['body_rate_error_max']:10.2e}"
            )
        lines.append(f"  {'simulator':24s} {'wall s per sim s':>17s} {'momentum drift / h':>19s}")
        for m in s["simulators"]:
            name = m["simulator"]
            if name == "basilisk":
                name = f"basilisk (step {m['step_s']:g} s)"
                note = f"  (servo {m['servo_wall_s_per_sim_s']:.2e} of it)"
            elif name == "env":
                name = f"env (dt {m['dt_s']:g} s)"
                note = f"  (Basilisk dynamics / env = {m['basilisk_wall_ratio']:.0f}x)"
            else:
                note = f"  ({m['function_evaluations']} RHS evaluations)"
            lines.append(
                f"  {name:24s} {m['wall_s_per_sim_s']:17.2e} {m['momentum_drift_per_h']:19.2e}{note}"
            )
        lines.append(
            f"  Basilisk wheel momentum stays within {s['wheel_momentum_error_max_per_h']:.1e} h;"
            f" gimbal rates up to {s['gimbal_rate_max']:.3f} rad/s, servo tracking within"
            f" {s['gimbal_rate_tracking_error_max']:.1e} rad/s"
        )
        lines.append("")
    return "\n".join(lines)


def plot(results: Sequence[CrossCheck], path: str) -> None:
    """Attitude and body-rate differences against Basilisk over time, one column per case."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, len(results), figsize=(4.2 * len(results), 6.0), squeeze=False)
    for col, r in enumerate(results):
        runs = [
            ("reference (Eq. 14 + gimbal momentum)", r.reference),
            ("paper model (Eq. 14)", r.paper_model),
        ]
        runs += [(f"CMGSlew-v0, dt {dt:g} s", run) for dt, run in r.env.items()]
        t = r.basilisk.time
        for label, run in runs:
            angle = np.degrees(rotation_angle(run.quaternion, r.basilisk.quaternion))
            rate = np.linalg.norm(run.omega - r.basilisk.omega, axis=-1)
            axes[0, col].semilogy(t[1:], angle[1:], label=label)
            axes[1, col].semilogy(t[1:], rate[1:], label=label)
        axes[0, col].set_title(r.case.name)
        axes[0, col].set_ylabel("attitude difference to Basilisk (deg)")
        axes[1, col].set_ylabel("body-rate difference to Basilisk (rad/s)")
        axes[1, col].set_xlabel("time (s)")
        for ax in axes[:, col]:
            ax.grid(True, which="major", alpha=0.3)
    axes[0, 0].legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m validation.basilisk_crosscheck``: run the cases, print the table."""
    parser = argparse.ArgumentParser(
        prog="python -m validation.basilisk_crosscheck", description=__doc__.split("\n\n")[0]
    )
    parser.add_argument("--cases", nargs="+", choices=sorted(CASES), default=list(CASES))
    parser.add_argument("--json", metavar="PATH", help="also write the numbers as JSON")
    parser.add_argument("--plot", metavar="PNG", help="also plot the differences over time")
    args = parser.parse_args(argv)
    from tqdm import tqdm

    results = []
    t0 = time.perf_counter()
    for name in tqdm(args.cases, desc="cross-check", unit="case"):
        results.append(crosscheck(CASES[name]))
    gimbal = [
        crosscheck_gimbal_dynamics(CASES[name], motor)
        for name in tqdm(args.cases, desc="gimbal dynamics", unit="case")
        for motor in MOTORS
    ]
    summaries = [r.summary for r in results]
    print(format_table(summaries))
    print(format_gimbal_table(gimbal))
    print(f"total wall time {time.perf_counter() - t0:.1f} s")
    if args.plot:
        plot(results, args.plot)
    if args.json:
        from cmg_gym.io import write_json

        write_json(
            args.json,
            {"basilisk_version": version("bsk"), "cases": summaries, "gimbal_dynamics": gimbal},
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())

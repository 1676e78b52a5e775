"""A privileged teacher: the classical regulator built with each episode's truth.

No controller that flies could be this one. It reads what the env reports in ``info``
and never puts in an observation: the true state (attitude, body rate, gimbal angles,
where the observation carries sensor bias and noise), and ``info["task"]``, what the
task features drew for the episode: the true inertia, wheel momentum and pyramid angle
(model uncertainty), the disturbance torque (fed forward), the stuck gimbal and the time
it sticks (steered around from that instant, with the other three CMGs). A student
trained from it (:mod:`training.learning.imitation`, DAgger) sees only the env's observations;
what the teacher knew it has to infer, from a memory of past observations
(:mod:`training.agents.memory`).

The law is the Eq. (18) regulator of :class:`baselines.policies.RegulatorPolicy`
(saturated body rate toward an intermediate target) with the stiffer gains of the
benchmark's ``gsr_tuned`` for model errors and disturbances (``k = 0.08``, ``k1 = 0.4``)
and the pseudoinverse (Eq. 9; GSR's dither, which depends on time and on the
distance to a singular state, is harder for a student to reproduce and changed
nothing here); with a stuck gimbal, the torque is met by the three others
(``C_j^-1 tau``, the isolation of :class:`baselines.policies.FaultTolerantRegulator`).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from baselines.feedback import tracking_torque
from baselines.policies import RegulatorPolicy
from baselines.steering import get_steering_law, limit_gimbal_rates
from cmg_gym import physics
from cmg_gym.config import SlewConfig
from cmg_gym.params import CMGCluster


class PrivilegedRegulator:
    """The labels (normalized gimbal rates ``(N, 4)``) of the regulator with the truth.

    ``label(observations, info, episode_start)``: the observations are not used (the
    student's are not the teacher's); ``info`` must hold the env's true state
    (``quaternion``, ``omega``, ``gimbal_angles``, ``time``), ``target_quaternion``
    (added by :func:`training.learning.imitation.rollout`) and, with task features, ``task``.
    """

    def __init__(
        self,
        config: SlewConfig,
        law: str = "pinv",
        k: float = 0.08,
        k1: float = 0.4,
        momentum_fraction: float = 0.35,
    ) -> None:
        self.config = config
        self.law = get_steering_law(law)
        self.law_name = law
        self.k, self.k1 = float(k), float(k1)
        self.momentum_fraction = float(momentum_fraction)
        self.max_rate = config.cluster.max_gimbal_rate
        self._regulators: dict[bytes, tuple[CMGCluster, RegulatorPolicy]] = {}

    def _regulator(
        self, inertia: np.ndarray, h: float, delta: float
    ) -> tuple[CMGCluster, RegulatorPolicy]:
        """The cluster and the regulator of one true model (cached: a model is drawn per
        episode, and building a config validates it)."""
        key = np.concatenate([np.ravel(inertia), [h, delta]]).tobytes()
        if key not in self._regulators:
            if len(self._regulators) > 4096:
                self._regulators.clear()
            cfg = self.config
            cluster = dataclasses.replace(cfg.cluster, wheel_momentum=h, pyramid_angle=delta)
            sc = dataclasses.replace(cfg.spacecraft, inertia=np.array(inertia))
            true = dataclasses.replace(cfg, spacecraft=sc, cluster=cluster)
            reg = RegulatorPolicy(true, self.law_name, k=self.k, k1=self.k1,
                                  momentum_fraction=self.momentum_fraction)  # fmt: skip
            self._regulators[key] = (cluster, reg)
        return self._regulators[key]

    def __call__(
        self, observations: np.ndarray, info: dict[str, Any], episode_start: np.ndarray
    ) -> np.ndarray:
        q = np.asarray(info["quaternion"], dtype=np.float64)
        n = q.shape[0]
        omega = np.asarray(info["omega"], dtype=np.float64)
        sigma = np.asarray(info["gimbal_angles"], dtype=np.float64)
        target = np.asarray(info["target_quaternion"], dtype=np.float64)
        t = np.broadcast_to(np.asarray(info["time"], dtype=np.float64), (n,))
        task = info.get("task", {})
        cfg = self.config
        inertia = np.asarray(task.get("inertia", np.broadcast_to(cfg.spacecraft.inertia, (n, 3, 3))))
        h = np.asarray(task.get("wheel_momentum", np.full(n, cfg.cluster.wheel_momentum)))
        delta = np.radians(
            np.asarray(task.get("pyramid_angle_deg", np.full(n, np.degrees(cfg.cluster.pyramid_angle))))
        )
        # the error quaternion conj(q) (x) q_target, scalar part >= 0, as the env's
        e = physics.quaternion_multiply(physics.quaternion_conjugate(q), target)
        e = np.where(e[:, :1] < 0, -e, e)
        disturbance = np.zeros((n, 3))
        if "constant_torque" in task:
            disturbance += np.asarray(task["constant_torque"], dtype=np.float64)
            rate = cfg.disturbance.gravity_gradient_rate if cfg.disturbance is not None else 0.0
            if rate > 0:
                r = np.einsum("nij,nj->ni", physics.dcm(q), np.asarray(task["nadir_inertial"]))
                ir = np.einsum("nij,nj->ni", inertia, r)
                disturbance += 3.0 * rate**2 * np.cross(r, ir)
        stuck = np.full(n, -1)
        if "fault_gimbal" in task:
            g = np.asarray(task["fault_gimbal"])
            ft = np.asarray(task["fault_time"], dtype=np.float64)
            # the fault acts on the interval that starts at fault_time: steer around it then
            stuck = np.where((g >= 0) & (t >= np.nan_to_num(ft, nan=np.inf) - 1e-9), g, -1)
        rates = np.empty((n, 4))
        # one regulator per distinct true model (one for all envs without model uncertainty)
        models: dict[bytes, list[int]] = {}
        for i in range(n):
            key = np.concatenate([inertia[i].ravel(), [h[i], delta[i]]]).tobytes()
            models.setdefault(key, []).append(i)
        for rows in models.values():
            i0 = rows[0]
            cluster, reg = self._regulator(inertia[i0], float(h[i0]), float(delta[i0]))
            idx = np.asarray(rows)
            q_body = physics.quaternion_conjugate(e[idx])
            q_ref = physics.quaternion_multiply(q_body, reg.intermediate_error(e[idx]))
            zero = np.zeros((idx.size, 3))
            tau = tracking_torque(
                q_body, omega[idx], physics.cmg_momentum(sigma[idx], cluster), q_ref, zero, zero,
                inertia[i0], k=self.k, k1=self.k1,
            )  # fmt: skip
            # Eq. (14) with an external torque: the CMGs absorb it, tau_cmg = tau_reg + tau_d
            tau = tau + disturbance[idx]
            r = self.law(sigma[idx], tau, cluster, time=t[idx]).gimbal_rates
            faulty = np.flatnonzero(stuck[idx] >= 0)
            if faulty.size:
                c = physics.cmg_jacobian(sigma[idx][faulty], cluster)
                for row, j in enumerate(faulty):
                    keep = [m for m in range(4) if m != stuck[idx][j]]
                    x = np.zeros(4)
                    x[keep] = np.linalg.lstsq(c[row][:, keep], tau[j], rcond=None)[0]
                    r[j] = limit_gimbal_rates(x, self.max_rate)
            rates[idx] = r
        return np.clip(rates / self.max_rate, -1.0, 1.0).astype(np.float32)

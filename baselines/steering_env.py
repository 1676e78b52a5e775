"""``CMGSteering-v0``: learn only the steering. A classical attitude law sets the torque;
the agent chooses the null motion.

The paper's subject is steering: turning a torque demand into gimbal rates while
keeping away from singular states. Here the Eq. (18) regulator of
:class:`baselines.policies.RegulatorPolicy` (saturated body rate) commands the CMG
torque ``tau``, the pseudoinverse (Eq. 9) gives the minimum-norm rates ``p = C^+ tau``,
and the agent adds a multiple of the unit null vector ``n_hat`` of ``C`` (Eqs. 10-11):
``sigma_dot = p + s n_hat``. Null motion produces no torque (``C n_hat = 0``), so the
commanded torque is met exactly whatever the agent does; what the agent decides is
where the gimbals go: away from singular states, and back to where they started.

Both shells (:class:`CMGSteeringEnv`, :class:`CMGSteeringVectorEnv`) wrap the
CMGSlew-v1 envs (same physics, same reward) and share :class:`SteeringLaw`'s batched
functions (compiled, row by row: :mod:`baselines.steering_kernel`), so sub-env ``i``
reset with ``seed + i`` is the single env with that seed, bit for bit.
Registered by ``import baselines``.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from baselines import steering_kernel as SK
from baselines.policies import RegulatorPolicy
from baselines.steering import limit_gimbal_rates, pseudoinverse_rates
from cmg_gym import physics
from cmg_gym.bench import BenchEnv
from cmg_gym.config import SlewConfigV1, real_number
from cmg_gym.env import CMGSlewV1Env
from cmg_gym.layout import OBS_V1
from cmg_gym.vector_env import CMGSlewV1VectorEnv

OBS_SIZE = SK.OBS_SIZE
"""The v1 observation, then ``n_hat`` (4), ``dm/ds`` along it (1), ``p / max_rate`` (4),
``tau / (h max_rate)`` (3), the previous null action (1)."""

STEERING_REWARD = {
    "attitude_weight": 0.0,
    "body_rate_weight": 0.0,
    "singularity_threshold": 0.5,
    "effort_weight": 0.1,
}
"""CMGSteering-v0's defaults of the v1 reward arguments: the agent cannot move the
attitude or the body rate (the law does), so those terms are off (with them on, an agent
learned nothing in 10 M steps: they drown what its null motion changes); the singularity
term is half its weight at ``m = 0.5`` (the margin a steering law is judged by), and the
effort term is lighter (the law's own rates are in it). Any of them can be set."""

BENCH_ENVS = [BenchEnv("CMGSteering-v0", {"random": 0.5}, {"random": 0.25}, {"random": 20.0})]
"""What ``cmg-gym bench`` measures of this env (entry-point group ``cmg_gym.bench_envs``),
with its targets: single env >= 0.5x Pendulum-v1, N = 1024 >= 0.25x
CartPoleVectorEnv, a reset of 1024 random slews <= 20 ms."""

GRADIENT_BOUND = SK.GRADIENT_BOUND
"""Bound of the observed directional derivative of ``m`` (its size stays below ~4)."""


class SteeringCommand:
    """What the law commands at a batch of states, ``(N, ...)``: columns of one packed array
    ``(N, COMMAND_SIZE)`` (:mod:`baselines.steering_kernel`)."""

    __slots__ = ("packed",)

    def __init__(self, packed: np.ndarray) -> None:
        self.packed = packed

    @property
    def torque(self) -> np.ndarray:
        """Eq. (18) CMG momentum rate (N m)."""
        return self.packed[:, SK.TORQUE]

    @property
    def rates(self) -> np.ndarray:
        """``C^+ tau`` after the rate limit (rad/s)."""
        return self.packed[:, SK.RATES]

    @property
    def null_vector(self) -> np.ndarray:
        """Unit null vector ``n_hat`` of ``C`` (0 at a singular state)."""
        return self.packed[:, SK.NULL_VECTOR]

    @property
    def lower(self) -> np.ndarray:
        """Smallest null-motion amount ``s`` (rad/s) keeping every gimbal within its rate limit."""
        return self.packed[:, SK.LOWER]

    @property
    def upper(self) -> np.ndarray:
        """Largest such ``s``."""
        return self.packed[:, SK.UPPER]

    @property
    def measure_slope(self) -> np.ndarray:
        """``grad m . n_hat``: how fast ``m`` changes per unit of ``s`` (1/rad)."""
        return self.packed[:, SK.MEASURE_SLOPE]

    @property
    def base(self) -> np.ndarray:
        """The Eq. (19) return null motion (rad/s) the agent's action is added to."""
        return self.packed[:, SK.BASE]


def _rows(observation: Any) -> np.ndarray:
    """Observations as a C-contiguous 2-D float32 or float64 array (the compiled variants)."""
    o = np.asarray(observation)
    if o.dtype != np.float32 and o.dtype != np.float64:
        o = o.astype(np.float64)
    return o if o.flags.c_contiguous else np.ascontiguousarray(o)


class SteeringLaw:
    """The torque law and the null-motion geometry of the steering task (batched).

    :meth:`command`, :meth:`rates` and :meth:`observation` are compiled
    (:mod:`baselines.steering_kernel`); :meth:`reference_command` and
    :meth:`reference_rates` are the same law in numpy over :mod:`baselines.policies` and
    :mod:`baselines.steering`, the reference the compiled law is tested against (rates
    within 1e-12 rad/s, the commanded torque exact).
    """

    def __init__(self, config: SlewConfigV1, max_null_rate: float, return_gain: float) -> None:
        self.config = config
        self.regulator = RegulatorPolicy(config, "pinv")
        self.max_rate = config.cluster.max_gimbal_rate
        self.max_null_rate = max_null_rate
        self.return_gain = return_gain
        cluster = config.cluster
        self.params = SK.law_parameters(
            config.spacecraft.inertia, cluster.wheel_momentum, cluster.pyramid_angle,
            self.max_rate, max_null_rate, return_gain, self.regulator.k, self.regulator.k1,
            self.regulator.momentum_fraction,
        )  # fmt: skip

    def command(self, observation: np.ndarray) -> SteeringCommand:
        """The law's command at observed states ``(N, 32)`` (v1 observations: the gimbal
        offset from the episode's start is in them)."""
        obs = _rows(observation)
        packed = np.empty((obs.shape[0], SK.COMMAND_SIZE))
        SK.command(obs, self.params, packed)
        return SteeringCommand(packed)

    def rates(self, command: SteeringCommand, action: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(gimbal rates (N, 4), applied s (N,))`` for agent actions ``(N, 1)`` in [-1, 1]."""
        n = command.packed.shape[0]
        rates, s = np.empty((n, 4)), np.empty(n)
        SK.rates(command.packed, _rows(action), self.params, rates, s)
        return rates, s

    def observation(
        self, obs_v1: np.ndarray, command: SteeringCommand, previous: np.ndarray
    ) -> np.ndarray:
        """The steering observation ``(N, OBS_SIZE)`` float32."""
        out = np.empty((obs_v1.shape[0], OBS_SIZE), dtype=np.float32)
        SK.observation(_rows(obs_v1), command.packed, previous, self.params, out)
        return out

    def reference_command(self, observation: np.ndarray) -> SteeringCommand:
        """:meth:`command` in numpy (Eqs. 9-11, 18, 19 as :mod:`baselines.policies` and
        :mod:`baselines.steering` compute them)."""
        tau, obs = self.regulator.torque(observation)
        sigma = obs["gimbal_angles"]
        cluster = self.config.cluster
        c = physics.cmg_jacobian(sigma, cluster)
        try:
            p = pseudoinverse_rates(c, tau)  # Eq. (9)
        except np.linalg.LinAlgError:  # an exactly singular C: least squares instead
            p = np.einsum("nij,nj->ni", np.linalg.pinv(c), tau)
        p = limit_gimbal_rates(p, self.max_rate)
        n = physics.null_vector(c)
        norm = np.linalg.norm(n, axis=-1, keepdims=True)
        n_hat = np.divide(n, norm, out=np.zeros_like(n), where=norm > 0)
        # |p_i + s n_i| <= max_rate for every gimbal: an interval of s that holds 0
        with np.errstate(divide="ignore", invalid="ignore"):
            a = (-self.max_rate - p) / n_hat
            b = (self.max_rate - p) / n_hat
        lo = np.where(n_hat > 0, a, np.where(n_hat < 0, b, -np.inf)).max(axis=-1)
        hi = np.where(n_hat > 0, b, np.where(n_hat < 0, a, np.inf)).min(axis=-1)
        lo = np.minimum(lo, 0.0)
        hi = np.maximum(hi, 0.0)
        grad = physics.singularity_gradient(sigma, cluster.pyramid_angle)
        slope = np.sum(grad * n_hat, axis=-1)
        # Eq. (19) with sigma_R = the episode's initial gimbal angles: the null motion that
        # brings the gimbals home, a = -k2 n_hat^T (sigma - sigma_0); the agent adds to it
        offset = np.asarray(observation, dtype=np.float64)[:, OBS_V1.gimbal_offset] * np.pi
        base = -self.return_gain * np.sum(n_hat * offset, axis=-1)
        columns = (tau, p, n_hat, lo[:, None], hi[:, None], slope[:, None], base[:, None])
        return SteeringCommand(np.concatenate(columns, axis=-1))

    def reference_rates(
        self, command: SteeringCommand, action: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`rates` in numpy."""
        a = np.clip(np.asarray(action, dtype=np.float64)[:, 0], -1.0, 1.0)
        s = np.clip(command.base + a * self.max_null_rate, command.lower, command.upper)
        return command.rates + s[:, None] * command.null_vector, s


def _bounds(config: SlewConfigV1) -> tuple[np.ndarray, np.ndarray]:
    low0, high0 = config.observation_bounds
    low = np.concatenate(
        [low0, -np.ones(4), [-GRADIENT_BOUND], -np.ones(4), -SK.TORQUE_BOUND * np.ones(3), [-1]]
    )
    high = np.concatenate(
        [high0, np.ones(4), [GRADIENT_BOUND], np.ones(4), SK.TORQUE_BOUND * np.ones(3), [1]]
    )
    return low.astype(np.float32), high.astype(np.float32)


def _max_null_rate(value: object) -> float:
    v = real_number(value, "max_null_rate")
    if v <= 0:
        raise ValueError(f"max_null_rate: must be > 0 rad/s, got {value!r}")
    return v


def _gain(value: object) -> float:
    v = real_number(value, "return_gain")
    if v < 0:
        raise ValueError(f"return_gain: must be >= 0 (1/s), got {value!r}")
    return v


class CMGSteeringEnv(gym.Env):
    r"""Steering only: the Eq. (18) regulator commands the torque, the agent the null motion.

    ## Description

    The spacecraft, scenarios and reward are those of ``CMGSlew-v1``
    (:class:`cmg_gym.env.CMGSlewV1Env`). Each step the Eq. (18) regulator toward the
    episode's target (the body rate saturated at 0.35 of the cluster's momentum
    capacity: :class:`baselines.policies.RegulatorPolicy`) commands a CMG torque
    ``tau``; the pseudoinverse gives ``p = C^+ tau`` (rate-limited as the ``pinv``
    law is); the agent's action ``a`` sets the null motion ``s n_hat`` with ``s = a *
    max_null_rate``, ``n_hat`` the unit null vector of ``C``. ``s`` is clipped to the
    interval that keeps every gimbal within ``max_gimbal_rate``, so the gimbal rates
    ``p + s n_hat`` produce exactly the torque ``C p`` of the ``pinv`` law, whatever
    the action (``info["commanded_torque"]``).

    ## Action Space

    ``Box(-1, 1, (1,), float32)``: the null-motion amount added to Eq. (19)'s, in units of
    ``max_null_rate``.

    ## Observation Space

    ``Box(low, high, (45,), float32)``:

    | Index | Observation | Min | Max |
    |-------|-------------|-----|-----|
    | 0-31 | the CMGSlew-v1 observation | as v1 | as v1 |
    | 32-35 | unit null vector ``n_hat`` of ``C`` at this state | -1 | 1 |
    | 36 | ``grad(m) . n_hat``, the change of ``m`` per rad of null motion | -8 | 8 |
    | 37-40 | ``p / max_gimbal_rate``, the law's minimum-norm rates | -1 | 1 |
    | 41-43 | ``tau / (h max_gimbal_rate)``, the commanded torque | -4 | 4 |
    | 44 | the previous action | -1 | 1 |

    ## Rewards

    ``CMGSlew-v1``'s terms with other defaults (:data:`STEERING_REWARD`): the agent moves
    ``m``, the gimbal offset and the effort, not the attitude or the body rate (the
    law does), so ``attitude_weight`` and ``body_rate_weight`` are 0; the singularity
    term ``-singularity_weight * m_s / (m + m_s)`` has ``m_s = 0.5``; ``effort_weight``
    is 0.1. ``info["reward_terms"]`` holds every term.

    ## Starting State

    As ``CMGSlew-v1``; default scenario ``"random"``.

    ## Episode End

    As ``CMGSlew-v1``; success by v1's rule.

    ## Arguments

    Those of ``CMGSlew-v1`` (default ``scenario="random"``), ``max_null_rate`` (float,
    default 0.5 rad/s: the null rate of an action of 1) and ``return_gain`` (float,
    default 0.2 1/s; the paper's ``k2`` is 0.5, which on one random slew in 50 pulled the
    gimbals through a singular state and left them 209 deg from home; 0 turns the Eq. 19
    part off).

    ## Vectorized environment

    ``gymnasium.make_vec("CMGSteering-v0", num_envs=N)`` returns
    :class:`CMGSteeringVectorEnv` over ``CMGSlew-v1``'s batched twin.

    ## Version History

    * v0: initial version.
    """

    metadata = {"render_modes": [], "render_fps": 20}

    def __init__(
        self,
        scenario: str = "random",
        max_null_rate: float = 0.5,
        return_gain: float = 0.2,
        **kwargs: Any,
    ):
        self.inner = CMGSlewV1Env(scenario=scenario, **{**STEERING_REWARD, **kwargs})
        self.config = self.inner.config
        self.law = SteeringLaw(self.config, _max_null_rate(max_null_rate), _gain(return_gain))
        low, high = _bounds(self.config)
        self.observation_space = spaces.Box(low, high, dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.render_mode = None
        self._command: SteeringCommand | None = None
        self._previous = np.zeros(1)

    @property
    def target_quaternion(self) -> np.ndarray:
        """The current episode's target attitude."""
        return self.inner.unwrapped.target_quaternion

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        obs, info = self.inner.reset(seed=seed, options=options)
        super().reset(seed=seed)
        self._previous = np.zeros(1)
        self._command = self.law.command(obs[None, :])
        return self.law.observation(obs[None, :], self._command, self._previous)[0], info

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._command is None:
            raise RuntimeError("step: call reset() before step()")
        a = _check_action(action, (1,))
        law = self.law
        rates, s = law.rates(self._command, a[None, :])
        obs, reward, terminated, truncated, info = self.inner.step(rates[0] / law.max_rate)
        info["commanded_torque"] = self._command.torque[0]
        info["null_motion"] = float(s[0])
        v = float(a[0])  # the clipped action (scalars: np.clip costs a tenth of the step)
        self._previous = np.array([-1.0 if v < -1.0 else (1.0 if v > 1.0 else v)])
        row = obs[None, :]
        self._command = law.command(row)
        steering_obs = law.observation(row, self._command, self._previous)[0]
        return steering_obs, reward, terminated, truncated, info


def _check_action(action: Any, shape: tuple[int, ...]) -> np.ndarray:
    a = np.asarray(action)
    if a.dtype.kind not in "fiu":
        raise ValueError(f"action: expected real numbers, got {action!r}")
    a = a.astype(np.float64)
    if a.shape != shape:
        raise ValueError(f"action: expected shape {shape}, got {a.shape}")
    if not (math.isfinite(a.flat[0]) if a.size == 1 else np.all(np.isfinite(a))):
        raise ValueError(f"action: must be finite, got {a.tolist()}")
    return a


class CMGSteeringVectorEnv(VectorEnv):
    """``num_envs`` CMGSteering-v0 envs stepped together (see :class:`CMGSteeringEnv`),
    over :class:`cmg_gym.vector_env.CMGSlewV1VectorEnv` (``autoreset_mode`` as there)."""

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(
        self,
        num_envs: int = 1,
        scenario: str = "random",
        max_null_rate: float = 0.5,
        return_gain: float = 0.2,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        **kwargs: Any,
    ) -> None:
        self.inner = CMGSlewV1VectorEnv(
            num_envs=num_envs,
            scenario=scenario,
            autoreset_mode=autoreset_mode,
            **{**STEERING_REWARD, **kwargs},
        )
        self.metadata = {**self.metadata, "autoreset_mode": self.inner.metadata["autoreset_mode"]}
        self.config = self.inner.config
        self.num_envs = self.inner.num_envs
        self.law = SteeringLaw(self.config, _max_null_rate(max_null_rate), _gain(return_gain))
        low, high = _bounds(self.config)
        self.single_observation_space = spaces.Box(low, high, dtype=np.float32)
        self.single_action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.render_mode = None
        self._command: SteeringCommand | None = None
        self._previous = np.zeros(self.num_envs)
        self._ended = np.zeros(self.num_envs, dtype=bool)  # NEXT_STEP: reset on the next step

    @property
    def target_quaternion(self) -> np.ndarray:
        """Each sub-env's current target attitude, ``(num_envs, 4)``."""
        return self.inner.target_quaternion

    def reset(
        self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        obs, info = self.inner.reset(seed=seed, options=options)
        mask = None if not options else options.get("reset_mask")
        idx = slice(None) if mask is None else np.asarray(mask, dtype=bool)
        self._previous[idx] = 0.0
        self._ended[idx] = False
        self._command = self.law.command(obs)
        return self.law.observation(obs, self._command, self._previous), info

    def step(
        self, actions: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        if self._command is None:
            raise RuntimeError("step: call reset() before step()")
        a = _check_action(actions, (self.num_envs, 1))
        rates, s = self.law.rates(self._command, a)
        restart = self._ended  # NEXT_STEP: these envs reset now and ignore the action
        obs, rewards, terminated, truncated, info = self.inner.step(rates / self.law.max_rate)
        if self.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP:
            self._ended = terminated | truncated
        info["commanded_torque"], info["null_motion"] = self._command.torque, s
        self._previous = np.where(restart, 0.0, np.clip(a[:, 0], -1.0, 1.0))
        if "final_obs" in info:  # SAME_STEP: the ended envs already show their next episode
            self._previous[info["_final_obs"]] = 0.0
            final = info["final_obs"]
            info["final_obs"] = self.law.observation(
                final, self.law.command(final), np.clip(a[:, 0], -1.0, 1.0)
            )
        self._command = self.law.command(obs)
        return (
            self.law.observation(obs, self._command, self._previous),
            rewards,
            terminated,
            truncated,
            info,
        )

    def close_extras(self, **kwargs: Any) -> None:
        self.inner.close()

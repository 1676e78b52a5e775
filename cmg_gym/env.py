"""``CMGSlew-v0`` and ``CMGSlew-v1``: rest-to-rest slews of a rigid spacecraft with a 4-CMG
pyramid, as single Gymnasium envs. The classes own the specifications (their docstrings)
and Gymnasium's bookkeeping (seeding, spaces, rendering); a step is
:class:`cmg_gym.core.SlewBatch`'s, with one env."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from cmg_gym import transition
from cmg_gym.config import (
    ConfigProperties,
    SlewConfig,
    SlewConfigV1,
    check_actions,
    check_seed,
    make_config,
)
from cmg_gym.core import SlewBatch
from cmg_gym.params import CMGCluster, Spacecraft

_ROW0 = np.zeros(1, dtype=np.int64)


class CMGSlewEnv(ConfigProperties, gym.Env):
    r"""Rest-to-rest attitude slews of a rigid spacecraft steered by a 4-CMG pyramid.

    ## Description

    The spacecraft is the paper's ASTREX test article (Vadali & Krishnan 1995): a
    rigid body with four single-gimbal control moment gyroscopes in a pyramid of
    angle ``delta = 15 deg``, each wheel carrying ``h = 542.32 N m s``. The agent
    commands the four gimbal rates; the CMG momentum rate ``tau = C(sigma) sigma_dot``
    turns the spacecraft through Eq. (14) with no external torque, so the total
    inertial angular momentum is conserved. The task is to slew to a target
    attitude and come to rest there while keeping the gimbals away from singular
    states, where ``C`` loses rank and the cluster cannot produce torque along
    some axis.

    Dynamics: Eq. (14) for the body rate and Eq. (12) for the quaternion, the
    gimbal rates held over each control interval ``dt``, integrated by RK4 with
    ``substeps`` steps per interval and the quaternion renormalized
    (:mod:`cmg_gym.kernel`).

    ## Action Space

    ``Box(-1, 1, (4,), float32)``: normalized gimbal rates. The commanded rates are
    ``sigma_dot = a * max_gimbal_rate`` (rad/s, 2 rad/s for ASTREX), held for one
    interval. Out-of-range actions are clipped to [-1, 1]; an action with NaN or
    inf, or of the wrong shape, raises ``ValueError`` and leaves the state as it was.

    ## Observation Space

    ``Box(low, high, (18,), float32)``, all physical units:

    | Index | Observation                                              | Min    | Max             |
    |-------|----------------------------------------------------------|--------|-----------------|
    | 0-3   | error quaternion ``conj(q) (x) q_target``, scalar first, scalar >= 0 | -1 | 1  |
    | 4-6   | body rate ``omega`` (rad/s, body axes), clipped to the bound | -omega_bound | omega_bound |
    | 7-10  | ``sin(sigma_i)`` of the gimbal angles                    | -1     | 1               |
    | 11-14 | ``cos(sigma_i)``                                         | -1     | 1               |
    | 15    | singularity measure ``m = det(Cn Cn^T)``, ``Cn = C / h`` | 0      | (4/3)^3         |
    | 16    | time since the start (s)                                 | 0      | horizon         |
    | 17    | time left to the horizon (s)                             | 0      | horizon         |

    The error quaternion is the target attitude seen from the body frame; it is
    the identity when the body is on target. With the elapsed time it is all a
    tracking controller needs: the paper's reference controller acts from this
    observation alone (``baselines.ReferencePolicy``).

    ## Rewards

    Per step, the sum of four terms, each <= 0, reported in ``info["reward_terms"]``:

    | Term          | Value                                                    | Weight default |
    |---------------|----------------------------------------------------------|----------------|
    | ``attitude``  | ``-attitude_weight * theta / pi``, theta the error angle | 1.0            |
    | ``singularity`` | ``-singularity_weight * max(0, 1 - m / singularity_threshold)`` | 0.5 (threshold 0.5) |
    | ``effort``    | ``-effort_weight * mean(a^2)``                           | 0.01           |
    | ``body_rate`` | ``-body_rate_weight * abs(omega) / body_rate_scale``     | 0.1 (scale 0.05 rad/s) |

    The singularity term is zero while ``m`` stays above the threshold (the paper's
    open-loop slew keeps ``m`` near 0.6-0.9) and grows linearly to the weight as
    ``m`` falls to 0. The body-rate term asks for rest at the end of a slew. If
    ``terminate_on_singularity`` is set, the terminating step also gets
    ``-singularity_penalty``.

    ## Starting State

    Chosen by ``scenario``:

    * ``"paper"``: exactly the paper's slew, 3-2-1 Euler angles (0, -30, 0) deg to
      (150, -30, 0) deg, gimbals at 0, at rest, total momentum 0.
    * ``"paper_yaw_offset"``: the same target from an initial yaw drawn uniformly
      in ``+-max_yaw_offset_deg`` (the paper's closed-loop case is 20 deg).
    * ``"random"``: uniformly random initial attitude; the target rotated from it
      about a random axis by an angle uniform in ``(0, random_max_angle_deg]``;
      random gimbal angles with zero CMG momentum (the spacecraft at rest with zero
      total momentum) and ``m >= random_min_measure``.
    * ``"x_axis_capture"``: the body spins holding ``3 h`` of momentum along body +x,
      gimbals at 0, and must stop where it started: the closed-loop form of the
      classic pseudoinverse trap (the momentum must pass the elliptic singular
      state at ``2 h cos(delta)``).
    * ``"z_axis_saturation"``: the same with ``0.9 * 4 h sin(delta)`` along the
      pyramid axis (+z), which carries the cluster toward momentum saturation.

    ``reset(options=...)`` sets any of ``"quaternion"``, ``"omega"``,
    ``"gimbal_angles"``, ``"target_quaternion"`` exactly, overriding the scenario.

    ## Episode End

    1. Truncation: the time reaches ``horizon`` (default 200 s: the paper's 150 s
       maneuver plus 50 s to settle), i.e. after ``ceil(horizon / dt)`` steps.
    2. Termination (off by default): if ``terminate_on_singularity`` is a number,
       the episode terminates when ``m`` falls below it.

    At the end, ``info["is_success"]`` is true when the attitude error is at most
    ``success_attitude_deg`` and ``|omega| <= success_rate`` (rad/s).

    ## Info

    After every reset and step, ``info`` holds the truth (also where the observation
    is measured with noise): ``time``, ``quaternion``, ``omega``, ``gimbal_angles``,
    ``gimbal_rates``, ``cmg_momentum``, ``total_momentum_inertial``,
    ``singularity_measure``, ``attitude_error_deg`` and ``reward_terms``; at the end
    ``is_success``; with a task feature on, ``task`` (what was drawn for the
    episode). The batched env returns the same keys as arrays with a leading env
    axis (``is_success`` with its mask ``_is_success``).

    ## Rendering

    ``render_mode="rgb_array"`` gives an ``(H, W, 3)`` uint8 frame: the body axes
    against the target axes, the four gimbal dials and the singularity measure over
    time. ``"human"`` shows the same frame in a window when a display exists.

    ## Arguments

    | Keyword | Type | Default | Meaning |
    |---------|------|---------|---------|
    | ``scenario`` | str | ``"paper"`` | ``"paper"``, ``"paper_yaw_offset"``, ``"random"``, or another name in ``cmg_gym.scenarios.SCENARIOS`` |
    | ``spacecraft`` | ``Spacecraft`` | ASTREX | inertia (kg m^2) |
    | ``cluster`` | ``CMGCluster`` | ASTREX | wheel momentum, pyramid angle, max gimbal rate |
    | ``dt`` | float | 0.5 | control interval (s) |
    | ``substeps`` | int | 2 | RK4 steps per interval |
    | ``horizon`` | float | 200.0 | episode length (s) |
    | ``max_yaw_offset_deg`` | float | 40.0 | yaw-offset range of ``"paper_yaw_offset"`` |
    | ``random_max_angle_deg`` | float | 150.0 | largest slew angle of ``"random"`` |
    | ``random_min_measure`` | float | 0.4 | smallest initial ``m`` of ``"random"`` |
    | ``attitude_weight`` | float | 1.0 | reward weight |
    | ``singularity_weight`` | float | 0.5 | reward weight |
    | ``singularity_threshold`` | float | 0.5 | ``m`` below which the singularity term is nonzero |
    | ``effort_weight`` | float | 0.01 | reward weight |
    | ``body_rate_weight`` | float | 0.1 | reward weight |
    | ``body_rate_scale`` | float | 0.05 | rad/s that costs one ``body_rate_weight`` |
    | ``terminate_on_singularity`` | float or None | None | terminate when ``m`` falls below this |
    | ``singularity_penalty`` | float | 50.0 | one-off reward penalty on that termination |
    | ``success_attitude_deg`` | float | 1.0 | success tolerance on the final error (deg) |
    | ``success_rate`` | float | 1e-3 | success tolerance on the final ``abs(omega)`` (rad/s) |
    | ``omega_bound`` | float | 1.0 | observation bound on each body-rate component (rad/s) |
    | ``render_mode`` | str or None | None | ``"rgb_array"`` or ``"human"`` |
    | ``model_uncertainty``, ``sensing``, ``disturbance``, ``actuator``, ``fault`` | dict or None | None | task features (:mod:`cmg_gym.tasks`), off by default |

    Bad input is refused before anything changes, with an error naming the argument
    as written and its bound: invalid values raise ``ValueError``; reset options
    and seeds are checked in full before the generator is reseeded; a configuration
    the fixed-step RK4 cannot follow (a gimbal turning more than a full turn per
    substep, a body rate beyond about 2 rad per substep) is refused.

    ## Vectorized environment

    ``gymnasium.make_vec("CMGSlew-v0", num_envs=N)`` returns
    :class:`cmg_gym.vector_env.CMGSlewVectorEnv`, which steps all N spacecraft in one
    compiled call over the same kernel; sub-env ``i`` reset with ``seed + i``
    reproduces this env reset with that seed. ``training.learning.vec_env.SB3VecEnv`` adapts
    it to Stable-Baselines3.

    ## Version History

    * v0: initial version.
    """

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 20}
    config_class: type[SlewConfig] = SlewConfig

    def __init__(
        self,
        scenario: str = "paper",
        spacecraft: Spacecraft | None = None,
        cluster: CMGCluster | None = None,
        render_mode: str | None = None,
        **kwargs: Any,
    ) -> None:
        self.config = make_config(
            self.config_class,
            {
                "scenario": scenario,
                "spacecraft": spacecraft if spacecraft is not None else Spacecraft(),
                "cluster": cluster if cluster is not None else CMGCluster(),
                **kwargs,
            },
        )
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode: expected one of {self.metadata['render_modes']}, got {render_mode!r}"
            )
        self.render_mode = render_mode
        low, high = self.config.observation_bounds
        self.observation_space = spaces.Box(low, high, dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(4,), dtype=np.float32)
        self._batch = SlewBatch(self.config, 1)
        self._started = False
        self._renderer = None

    @property
    def target_quaternion(self) -> np.ndarray:
        """The current episode's target attitude."""
        return self._batch.q_target[0].copy()

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        # Options and seed are checked in full before the generator is reseeded or drawn from.
        checked = self.config.check_reset_options(options)
        check_seed(seed)
        super().reset(seed=seed)
        x, qt = self.config.initial_states([self.np_random], checked)
        batch = self._batch
        batch.reset(_ROW0, x, qt, [self.np_random])
        self._started = True
        if self.render_mode == "human":
            self.render()
        terms = transition.reset_terms(self.config, batch.y, batch.sigma0)
        return batch.obs[0], self._info({k: v[0] for k, v in terms.items()})

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if not self._started:
            raise RuntimeError("step: call reset() before step()")
        a = check_actions(action, (4,))
        out = self._batch.step(a[None, :], single=True)
        info = self._info(out.reward_terms)
        terminated, truncated = bool(out.terminated), bool(out.truncated)
        if terminated or truncated:
            info["is_success"] = bool(transition.is_success(self.config, self._batch.y[0]))
        if self.render_mode == "human":
            self.render()
        return self._batch.obs[0], float(out.reward), terminated, truncated, info

    def _info(self, reward_terms: dict[str, Any]) -> dict[str, Any]:
        """The single env's ``info``: row 0 of the batch's (views and scalars)."""
        batch = self._batch
        info = transition.info(batch.y[0], batch.single_steps * self.config.dt, reward_terms)
        if batch.task is not None:
            info["task"] = {k: v[0] for k, v in batch.task.info().items()}
        return info

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            gym.logger.warn(
                "render: no render_mode was given; use gymnasium.make(..., render_mode='rgb_array')"
            )
            return None
        if not self._started:
            raise RuntimeError("render: call reset() first")
        from cmg_gym.rendering import Renderer

        if self._renderer is None:
            self._renderer = Renderer(self.config, human=self.render_mode == "human")
        batch = self._batch
        t = float(batch.steps[0] * self.config.dt)
        frame = self._renderer.draw(batch.y[0], batch.q_target[0], t)
        return None if self.render_mode == "human" else frame

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


class CMGSlewV1Env(CMGSlewEnv):
    r"""``CMGSlew-v1``: the same slews, with an observation and a reward for precision,
    rest, singularity margin, repeatability and smooth gimbal motion.

    ## Description

    The dynamics, scenarios, reset options, action and episode end are those of
    ``CMGSlew-v0`` (:class:`CMGSlewEnv`). What changes is what the agent sees and what
    it is paid for. v0's reward stops pulling near zero error (``-theta / pi`` has
    the same small slope everywhere, swamped by the other terms near the target:
    agents settled at fixed 0.14-0.28 deg biases), ignores where the gimbals end
    (agents drifted hundreds of degrees) and is indifferent to ``m`` above 0.5
    (agents rode close to singular states). v1 measures the attitude error, the
    body rate and the gimbal offset on logarithmic scales that keep pulling all the
    way to zero, pays for singularity margin over the whole range of ``m``, asks for
    the gimbals back where the episode started once on target (the paper's null
    motion, Eq. 19, does that for the reference), and for smooth, economical
    gimbal motion.

    ## Action Space

    ``Box(-1, 1, (4,), float32)``, normalized gimbal rates, as in v0.

    ## Observation Space

    ``Box(low, high, (32,), float32)``; entries 0-17 are v0's observation, so every
    policy written for v0 reads them unchanged (``cmg_gym.layout.OBS_V1``):

    | Index | Observation                                              | Min    | Max             |
    |-------|----------------------------------------------------------|--------|-----------------|
    | 0-17  | v0's observation (error quaternion, body rate, sin/cos of the gimbal angles, ``m``, time, time left) | as v0 | as v0 |
    | 18-20 | error rotation vector, log-scaled: ``axis(e) * L(theta, attitude_scale_deg, 180 deg)`` | -1 | 1 |
    | 21-23 | body rate, log-scaled: ``omega / abs(omega) * L(abs(omega), body_rate_scale, omega_bound)`` | -1 | 1 |
    | 24-27 | gimbal offset from the episode's start, ``wrap(sigma - sigma_0) / pi`` | -1 | 1 |
    | 28-31 | the previous step's (clipped) action, 0 after a reset   | -1     | 1               |

    with ``L(x, s, top) = log(1 + x / s) / log(1 + top / s)``: 0 at 0, 1 at ``top``,
    and steep near 0, so a 0.01 deg error reads 0.08 (``attitude_scale_deg = 0.01``)
    where the error quaternion's vector part reads 9e-5.

    ## Rewards

    Per step, the sum of six terms, each <= 0 and at most its weight in size, in
    ``info["reward_terms"]``; ``theta`` is the attitude error:

    | Term | Value | Default |
    |------|-------|---------|
    | ``attitude`` | ``-attitude_weight * (theta / pi + L(theta, attitude_scale_deg, 180 deg)) / 2`` | 1.0, scale 0.01 deg |
    | ``body_rate`` | ``-body_rate_weight * L(abs(omega), body_rate_scale, omega_bound)`` | 0.5, scale 1e-4 rad/s |
    | ``singularity`` | ``-singularity_weight * m_s / (m + m_s)``, ``m_s = singularity_threshold`` | 1.0, ``m_s`` 0.1 |
    | ``gimbal_return`` | ``-gimbal_return_weight * (d / 360 deg + L(d, gimbal_return_scale_deg, 360 deg)) / 2``, ``d = abs(wrap(sigma - sigma_0))`` | 0.5, scale 0.5 deg |
    | ``effort`` | ``-effort_weight * mean(a^2)`` | 1.0 |
    | ``smoothness`` | ``-smoothness_weight * mean((a - a_prev)^2) / 4`` | 0.05 |

    The attitude and gimbal-return terms are half linear (they pull from far away,
    where a logarithm is nearly flat) and half logarithmic (it keeps pulling to zero error: 0.01 deg still
    costs 3.5% of the weight, against 0.006% in v0). The singularity term falls
    smoothly over all of ``m``: half its weight at ``m = m_s``, a ninth at ``m = 0.8``
    (a v0 agent sees no difference between ``m = 0.5`` and ``m = 0.9``). The rest and
    gimbal-return terms hold on every step: their logarithms make a slow motion cost
    nearly as much as a fast one, so they price the time spent moving, and a slew pays
    to be short and to end at rest with the gimbals home. (Gating them on the error, or
    the return on time, made arriving cost more than staying away: agents stopped
    9-15 deg short.) With ``terminate_on_singularity`` set, the ``termination`` term is
    ``-singularity_penalty`` on the terminating step and 0 otherwise, as in v0. Each
    term's weight is a constructor argument; the documentation's agents page ("The
    reward ablation") shows what removing each does to trained agents.

    ## Starting State

    As v0.

    ## Episode End

    As v0 (``info["is_success"]``: final error <= ``success_attitude_deg`` and
    ``abs(omega) <= success_rate``).

    ## Arguments

    Those of v0, with v1's meaning and defaults where they differ, plus v1's own:

    | Keyword | Type | Default | Meaning |
    |---------|------|---------|---------|
    | ``singularity_weight`` | float | 1.0 | weight of the singularity term |
    | ``singularity_threshold`` | float | 0.1 | ``m_s``: the singularity term is half its weight at ``m = m_s`` |
    | ``effort_weight`` | float | 1.0 | weight of the effort term (v0: 0.01, which no agent noticed) |
    | ``body_rate_weight`` | float | 0.5 | weight of the rest term |
    | ``body_rate_scale`` | float | 1e-4 | rad/s where the rest term's logarithm turns |
    | ``attitude_scale_deg`` | float | 0.01 | deg where the attitude term's logarithm turns |
    | ``gimbal_return_weight`` | float | 0.5 | weight of the gimbal-return term |
    | ``gimbal_return_scale_deg`` | float | 0.5 | deg where its logarithm turns |
    | ``smoothness_weight`` | float | 0.05 | weight of the action-change term |

    ## Vectorized environment

    ``gymnasium.make_vec("CMGSlew-v1", num_envs=N)`` returns
    :class:`cmg_gym.vector_env.CMGSlewV1VectorEnv` (the same kernel and the same
    :mod:`cmg_gym.transition` functions); sub-env ``i`` reset with ``seed + i`` is this
    env reset with that seed, bit for bit.

    ## Version History

    * v1: log-scaled precision, rest and gimbal-return terms; singularity margin over
      all ``m``; smoothness; 32-entry observation.
    * v0: initial version (:class:`CMGSlewEnv`).
    """

    config_class = SlewConfigV1

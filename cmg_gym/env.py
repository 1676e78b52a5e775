"""``CMGSlew-v0``: rest-to-rest slews of a rigid spacecraft with a 4-CMG pyramid."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from cmg_gym import kernel as K
from cmg_gym import layout as L
from cmg_gym import transition
from cmg_gym.config import ConfigProperties, SlewConfig, check_actions, pack_states
from cmg_gym.params import CMGCluster, Spacecraft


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

    Invalid values raise ``ValueError`` naming the argument.

    ## Vectorized environment

    ``gymnasium.make_vec("CMGSlew-v0", num_envs=N)`` returns
    :class:`cmg_gym.vector_env.CMGSlewVectorEnv`, which steps all N spacecraft in one
    compiled call over the same kernel; sub-env ``i`` reset with ``seed + i``
    reproduces this env reset with that seed. ``training.vec_env.SB3VecEnv`` adapts
    it to Stable-Baselines3.

    ## Version History

    * v0: initial version.
    """

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 20}

    def __init__(
        self,
        scenario: str = "paper",
        spacecraft: Spacecraft | None = None,
        cluster: CMGCluster | None = None,
        render_mode: str | None = None,
        **kwargs: Any,
    ) -> None:
        self.config = SlewConfig(
            scenario=scenario,
            spacecraft=spacecraft if spacecraft is not None else Spacecraft(),
            cluster=cluster if cluster is not None else CMGCluster(),
            **kwargs,
        )
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode: expected one of {self.metadata['render_modes']}, got {render_mode!r}"
            )
        self.render_mode = render_mode
        low, high = self.config.observation_bounds
        self.observation_space = spaces.Box(low, high, dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(4,), dtype=np.float32)
        self._model = self.config.kernel_model
        self._x: np.ndarray | None = None
        self._x_spare = np.empty((1, L.STATE_SIZE))
        self._time = np.zeros(1)  # the kernel's time argument, refilled each step
        self._qt = np.zeros((1, 4))
        self._t = 0.0
        self._steps = 0
        self._row: np.ndarray | None = None
        self._renderer = None

    @property
    def target_quaternion(self) -> np.ndarray:
        """The current episode's target attitude."""
        return self._qt[0].copy()

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        # Options are checked in full before the generator is reseeded or drawn from.
        checked = self.config.check_reset_options(options)
        super().reset(seed=seed)
        ic = self.config.initial_condition(self.np_random, checked)
        x, qt = pack_states([ic])
        y, obs = K.measure(x, qt, np.zeros(1), model=self._model)
        self._x, self._qt, self._t, self._steps = x, qt, 0.0, 0
        self._row = y[0]
        self._obs = obs[0]
        if self.render_mode == "human":
            self.render()
        return obs[0], transition.info(y[0], 0.0, transition.reset_terms(self.config, y[0]))

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._x is None:
            raise RuntimeError("step: call reset() before step()")
        a = check_actions(action, (4,))
        steps = self._steps + 1
        t = steps * self.config.dt
        self._time[0] = t
        # Two state buffers in turn: the kernel writes the new state into the spare one.
        x_new, y, obs = K.step(
            self._x, a[None, :], self._qt, self._time, model=self._model, out=self._x_spare
        )
        row = y[0]
        self._x_spare, self._x = self._x, x_new
        self._t, self._steps, self._row, self._obs = t, steps, row, obs[0]
        out = transition.outcome(self.config, row, steps)
        info = transition.info(row, t, out.reward_terms)
        terminated, truncated = bool(out.terminated), bool(out.truncated)
        if terminated or truncated:
            info["is_success"] = bool(transition.is_success(self.config, row))
        if self.render_mode == "human":
            self.render()
        return obs[0], float(out.reward), terminated, truncated, info

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            gym.logger.warn(
                "render: no render_mode was given; use gymnasium.make(..., render_mode='rgb_array')"
            )
            return None
        if self._row is None:
            raise RuntimeError("render: call reset() first")
        from cmg_gym.rendering import Renderer

        if self._renderer is None:
            self._renderer = Renderer(self.config, human=self.render_mode == "human")
        frame = self._renderer.draw(self._row, self._qt[0], self._t)
        return None if self.render_mode == "human" else frame

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

"""``SlewBatch``: the state of N CMGSlew episodes and one step of all of them.

The one implementation both env shells drive (:class:`cmg_gym.env.CMGSlewEnv` with
N = 1, :class:`cmg_gym.vector_env.CMGSlewVectorEnv` with N sub-envs), so they cannot
disagree: the shells keep only Gymnasium's bookkeeping (seeding, autoreset, the
shapes of their returns). A step is the pipeline

    actuator (cmg_gym.tasks) -> kernel (cmg_gym.kernel) -> sensing (cmg_gym.tasks)
    -> observation and outcome (cmg_gym.transition, by env version)

over arrays with one row per env.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from cmg_gym import kernel as K
from cmg_gym import kernel_v1, transition
from cmg_gym import layout as L
from cmg_gym.config import SlewConfig
from cmg_gym.kernel import NO_TORQUE
from cmg_gym.tasks import TaskState


class SlewBatch:
    """N episodes of one env ``config``: their states, and :meth:`reset` / :meth:`step`.

    Attributes after a reset or step (rows are envs): ``x`` the packed states,
    ``q_target``, ``steps`` (steps taken in the episode), ``y`` the kernel output (the
    truth), ``obs`` the observations. ``y`` and ``obs`` are replaced, never written
    in place, once handed out (infos and observations are views of them).
    """

    def __init__(self, config: SlewConfig, n: int) -> None:
        self.config = config
        self.n = n
        self.task = TaskState(config, n) if config.has_task_features else None
        self._model = config.kernel_model
        low, _ = config.observation_bounds
        self.x = np.zeros((n, L.STATE_SIZE))
        self._x_spare = np.zeros((n, L.STATE_SIZE))  # the kernel writes new states here
        self.q_target = np.zeros((n, 4))
        self.steps = np.zeros(n, dtype=np.int64)
        self._time = np.zeros(n)
        self.y = np.zeros((n, L.OUT_SIZE))
        self.obs = np.zeros((n, len(low)), dtype=np.float32)
        # v1: each episode's initial gimbal angles and the previous step's action
        self.sigma0 = np.zeros((n, 4))
        self.previous_action = np.zeros((n, 4))
        self._action_spare = np.zeros((n, 4))  # the single env's next previous_action
        # the single v1 env's scratch for kernel_v1.step (its outcome is turned into scalars)
        self._work = (
            np.empty((n, L.OBS_SIZE), dtype=np.float32),
            np.empty((n, kernel_v1.V1_TERMS)),
            np.empty(n),
            np.empty(n, dtype=bool),
        )
        self.single_steps = 0

    def reset(
        self, idx: np.ndarray, x: np.ndarray, qt: np.ndarray, rngs: list[np.random.Generator]
    ) -> None:
        """Start new episodes in envs ``idx`` from packed initial states ``x`` ``(k, 11)`` and
        targets ``qt`` ``(k, 4)`` (:meth:`cmg_gym.config.SlewConfig.initial_states`); task
        features draw their episode from ``rngs[i]`` after the scenario did."""
        cfg = self.config
        n = len(idx)
        model = self._model
        if self.task is not None:
            self.task.draw(idx, rngs)
            model = self.task.model(idx)
        rates = None if self.task is None else self.task.rates(idx)
        y, obs = K.measure(x, qt, np.zeros(n), model=model, gimbal_rates=rates)
        if self.task is not None:
            y_seen, obs = self.task.sense(y, obs, np.zeros(n, dtype=np.int64), rows=idx)
        else:
            y_seen = y
        if cfg.version == 1:
            self.sigma0[idx] = x[:, L.SIGMA]
            self.previous_action[idx] = 0.0
            zeros = np.zeros((n, 4))
            obs = transition.v1_step(
                cfg, y, obs, x[:, L.SIGMA], zeros, zeros, 0, None if y_seen is y else y_seen
            )[0]
        self.x[idx], self.q_target[idx], self.steps[idx] = x, qt, 0
        self.single_steps = int(self.steps[0])  # steps of env 0 as an int (the single env's)
        # Copy on write: earlier observations and infos handed out are views of these.
        self.y, self.obs = self.y.copy(), self.obs.copy()
        self.y[idx], self.obs[idx] = y, obs

    def step(
        self, actions: np.ndarray, hold: np.ndarray | None = None, single: bool = False
    ) -> transition.Outcome:
        """Advance every env by one interval with ``actions`` ``(N, 4)`` (checked by the
        caller); envs where ``hold`` is true keep their state (the vector env resets
        them: NEXT_STEP autoreset) and get reward 0, no episode end. Returns the outcome,
        of shape ``(N,)`` each, or (``single``, N = 1) as scalars: the single env's."""
        cfg = self.config
        task = self.task
        if single and (task is None or task.kernel_only):
            return self._step_single(actions)
        steps = self.steps + 1
        np.multiply(steps, cfg.dt, out=self._time)
        if task is None:
            # this batch's own arrays (shapes fixed at construction), the actions checked
            # by the shell: the kernel's argument checks can be skipped
            x_new = self._x_spare
            if cfg.version == 1:  # the kernel and the v1 rows in one call
                applied = np.empty((self.n, 4))
                y, obs, terms, reward, terminated = kernel_v1.step(
                    self.x, actions, self.q_target, self._time, self._model, NO_TORQUE,
                    self.sigma0, self.previous_action, cfg.v1_params, x_new, applied,
                )  # fmt: skip
                self.previous_action = applied
                out = transition.v1_rows_outcome(cfg, terms, reward, terminated, steps)
            else:
                _, y, obs = K.step_checked(
                    self.x, actions, self.q_target, self._time, self._model, NO_TORQUE, x_new
                )
                out = transition.outcome(cfg, y, steps)
        else:
            out, x_new, y, obs = self._step_task(actions, steps, single)
        if hold is not None and hold.any():
            keep = ~hold
            y = np.where(keep[:, None], y, self.y)
            obs = np.where(keep[:, None], obs, self.obs)
            steps = np.where(keep, steps, 0)
            reward = np.where(keep, out.reward, 0.0)
            out = transition.Outcome(reward, out.terminated & keep, out.truncated & keep,
                                     out.reward_terms)  # fmt: skip
        # Two state buffers in turn (neither is handed out).
        self._x_spare, self.x = self.x, x_new
        self.y, self.obs, self.steps = y, obs, steps
        self.single_steps = int(steps[0])
        return out

    def _step_task(
        self, actions: np.ndarray, steps: np.ndarray, single: bool
    ) -> tuple[transition.Outcome, np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`step` with task features: ``(outcome, x_new, y, obs)``. The actuator
        shapes the rates, the kernel runs with the drawn model and the disturbance, and
        the observation is made of the measured rows."""
        cfg = self.config
        task = self.task
        assert task is not None
        applied = task.actuate(actions, steps)
        x_new, y, obs = K.step(
            self.x,
            applied,
            self.q_target,
            self._time,
            model=task.model(),
            torque=task.torque(self.x),
            out=self._x_spare,
            gimbal_rates=task.rates(),
        )
        task.commit(applied, y=y)
        y_seen, obs = task.sense(y, obs, steps)
        if cfg.version == 1:
            obs, out, self.previous_action = transition.v1_step(
                cfg, y, obs, self.sigma0, applied, self.previous_action,
                int(steps[0]) if single else steps, None if y_seen is y else y_seen, single,
            )  # fmt: skip
        elif single:
            # the same rules on the one row: scalars, without the cost of (1,)-arrays
            out = transition.outcome(cfg, y[0], int(steps[0]))
        else:
            out = transition.outcome(cfg, y, steps)
        return out, x_new, y, obs

    def _step_single(self, actions: np.ndarray) -> transition.Outcome:
        """:meth:`step` for one nominal env: the same calls on Python scalars (the single
        env's hot path, about half the cost of the batched bookkeeping). Task features that
        act in the kernel alone (:attr:`cmg_gym.tasks.TaskState.kernel_only`) take it too,
        with their model and gimbal rates: the same calls as their own path makes."""
        cfg = self.config
        task = self.task
        model, rates = self._model, K.NO_RATES
        if task is not None:
            model = task.model()
            rates = task.rates() if task.gimbal_dynamics else K.NO_RATES
        k = self.single_steps + 1
        self._time[0] = k * cfg.dt
        # the arrays are this batch's own (shapes fixed at construction), the actions
        # checked by the shell: the kernel's argument checks can be skipped
        if cfg.version == 1:
            # the kernel and the v1 rows in one call; two action buffers in turn, as the
            # states (the clipped action is not handed out)
            applied = self._action_spare
            y, obs, terms, reward, terminated = kernel_v1.step(
                self.x, actions, self.q_target, self._time, model, NO_TORQUE,
                self.sigma0, self.previous_action, cfg.v1_params, self._x_spare, applied,
                self._work, rates,
            )  # fmt: skip
            out = transition.v1_rows_outcome(cfg, terms, reward, terminated, k, single=True)
            self._action_spare, self.previous_action = self.previous_action, applied
        else:
            x_new, y, obs = K.step_checked(
                self.x, actions, self.q_target, self._time, model, NO_TORQUE,
                self._x_spare, rates,
            )  # fmt: skip
            out = transition.outcome(cfg, y[0], k)
        if task is not None:
            task.commit(actions, y=y)
        x_new = self._x_spare
        self._x_spare, self.x = self.x, x_new
        self.y, self.obs = y, obs
        self.steps[0] = self.single_steps = k
        return out

    def info(
        self,
        rows: Any = slice(None),
        reward_terms: dict[str, np.ndarray] | None = None,
        done: np.ndarray | None = None,
    ) -> dict[str, Any]:
        """The batched ``info`` of envs ``rows`` in their current state: after a step pass
        its ``reward_terms``; without them the state is taken as a reset (the reward terms
        at zero action). ``done`` marks where ``is_success`` is filled."""
        y = self.y[rows]
        if reward_terms is None:
            reward_terms = transition.reset_terms(self.config, y, self.sigma0[rows])
        else:
            reward_terms = dict(reward_terms)  # the shells may write restart rows into it
        info = transition.info(y, self.steps[rows] * self.config.dt, reward_terms)
        if done is not None and done.any():
            info["is_success"] = transition.is_success(self.config, y) & done
            info["_is_success"] = done.copy()
        if self.task is not None:
            info["task"] = self.task.info(rows)
        return info

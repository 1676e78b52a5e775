"""Residual reinforcement learning: a learned, bounded correction on a classical policy.

The agent's action ``a_rl`` in [-1, 1]^4 is added, scaled, to the action of a
classical base policy (default: the paper's reference controller),
``a = clip(a_base + scale * a_rl, -1, 1)``. With ``a_rl = 0`` the env behaves as
under the base policy, so training starts from the classical controller's
performance and only has to learn what improves on it.

:class:`ResidualWrapper` wraps one ``CMGSlew-v0`` env (it also works as an RL Zoo
``env_wrapper``); :class:`ResidualVecEnv` wraps an SB3 ``VecEnv`` such as
:class:`training.learning.vec_env.SB3VecEnv` and calls the base policy once per batch.
Both see the raw observations (they sit under ``VecNormalize``). The policy that
acts with a trained correction, :class:`ResidualPolicy`, and the combination rule are in
:mod:`training.agents.residual` (torch-free) and re-exported here.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper
from stable_baselines3.common.vec_env.base_vec_env import VecEnvStepReturn

from baselines.policy import Policy
from cmg_gym.config import SlewConfig
from training.agents.residual import (  # re-exported: the torch-free half of residual RL
    DEFAULT_SCALE,
    PROJECTIONS,
    ResidualPolicy,
    check_projection,
    check_scale,
    combine,
    make_base_policy,
    project,
)

__all__ = [
    "DEFAULT_SCALE",
    "PROJECTIONS",
    "ResidualPolicy",
    "ResidualVecEnv",
    "ResidualWrapper",
    "check_projection",
    "check_scale",
    "combine",
    "make_base_policy",
    "project",
]


class ResidualWrapper(gym.Wrapper):
    """One ``CMGSlew-v0`` env whose action is a correction on ``base``'s action.

    ``base`` is a policy name (see :func:`make_base_policy`) or a ``Policy``; ``scale``
    bounds the correction; ``projection`` (:data:`PROJECTIONS`) restricts it, ``"null"`` to
    torque-free gimbal motion of the env's nominal cluster. Observation and action spaces
    are the env's.
    """

    def __init__(
        self,
        env: gym.Env,
        base: str | Policy = "reference",
        scale: float = DEFAULT_SCALE,
        projection: str = "none",
    ):
        super().__init__(env)
        self.scale = check_scale(scale)
        self.projection = check_projection(projection)
        self.cluster = env.unwrapped.config.cluster
        self.base_name = base if isinstance(base, str) else type(base).__name__
        self.base = make_base_policy(base, env.unwrapped.config) if isinstance(base, str) else base
        self._obs: np.ndarray | None = None
        self._start = True

    def reset(self, **kwargs: Any) -> tuple[np.ndarray, dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        self._obs, self._start = obs, True
        return obs, info

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._obs is None:
            raise RuntimeError("step: call reset() before step()")
        a_base, _ = self.base.predict(
            self._obs[None, :], episode_start=np.array([self._start]), deterministic=True
        )
        shape = self.env.action_space.shape
        a_rl = np.asarray(action, dtype=np.float64).reshape(shape)
        if self.projection != "none":
            a_rl = project(a_rl, self._obs, self.projection, self.cluster)
        a = combine(a_base[0], a_rl, self.scale)
        obs, reward, terminated, truncated, info = self.env.step(a)
        self._obs, self._start = obs, False
        info["base_action"] = a_base[0]
        return obs, reward, terminated, truncated, info


class ResidualVecEnv(VecEnvWrapper):
    """An SB3 ``VecEnv`` whose actions are corrections on ``base``'s batched actions."""

    def __init__(
        self,
        venv: VecEnv,
        config: SlewConfig,
        base: str | Policy = "reference",
        scale: float = DEFAULT_SCALE,
        projection: str = "none",
    ) -> None:
        super().__init__(venv)
        self.scale = check_scale(scale)
        self.projection = check_projection(projection)
        self.cluster = config.cluster
        self.base_name = base if isinstance(base, str) else type(base).__name__
        self.base = make_base_policy(base, config) if isinstance(base, str) else base
        self._obs: np.ndarray | None = None
        self._starts = np.ones(venv.num_envs, dtype=bool)
        self._rl_actions: np.ndarray | None = None

    def reset(self) -> np.ndarray:
        obs = self.venv.reset()
        self._obs = np.asarray(obs)
        self._starts = np.ones(self.num_envs, dtype=bool)
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        if self._obs is None:
            raise RuntimeError("step_async: call reset() first")
        a_base, _ = self.base.predict(self._obs, episode_start=self._starts, deterministic=True)
        shape = (self.num_envs, *self.action_space.shape)
        a_rl = np.asarray(actions).reshape(shape)
        if self.projection != "none":
            a_rl = project(a_rl, self._obs, self.projection, self.cluster)
        a = combine(a_base, a_rl, self.scale)
        self.venv.step_async(a)

    def step_wait(self) -> VecEnvStepReturn:
        obs, rewards, dones, infos = self.venv.step_wait()
        self._obs = np.asarray(obs)
        self._starts = np.asarray(dones, dtype=bool).copy()
        return obs, rewards, dones, infos

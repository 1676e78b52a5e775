"""The one policy interface every controller in this project follows.

It is Stable-Baselines3's: ``predict(observation, state=None, episode_start=None,
deterministic=True) -> (action, state)``, so ``stable_baselines3.common.evaluation.
evaluate_policy`` and our own evaluation loop accept classical and learned
policies alike. Observations may be one ``(18,)`` vector or a batch ``(N, 18)``;
the action has the matching shape ``(4,)`` or ``(N, 4)``, normalized to [-1, 1].
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np

from cmg_gym.config import observation_array


@runtime_checkable
class Policy(Protocol):
    """Anything with SB3's ``predict`` signature."""

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]: ...


class BatchedPolicy:
    """Base class: subclasses implement :meth:`act` on a batch ``(N, 18)`` of float64
    observations and return gimbal rates in rad/s ``(N, 4)``; this class handles
    single/batched shapes, validation, and clipping to the normalized action box."""

    def __init__(self, max_gimbal_rate: float) -> None:
        if not max_gimbal_rate > 0:
            raise ValueError(f"max_gimbal_rate: must be > 0, got {max_gimbal_rate}")
        self.max_gimbal_rate = float(max_gimbal_rate)

    def act(self, observation: np.ndarray, episode_start: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        obs = observation_array(observation, np.float64)
        single = obs.ndim == 1
        batch = obs[None, :] if single else obs
        if not np.all(np.isfinite(batch)):
            raise ValueError("observation: contains NaN or inf")
        n = batch.shape[0]
        if episode_start is None:
            starts = np.zeros(n, dtype=bool)
        else:
            starts = np.broadcast_to(np.asarray(episode_start, dtype=bool).reshape(-1), (n,))
        rates = self.act(batch, starts)
        action = np.clip(rates / self.max_gimbal_rate, -1.0, 1.0).astype(np.float32)
        return (action[0] if single else action), state

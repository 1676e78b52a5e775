"""What a student remembers: the episode's first observation beside the current one.

The reference acts on its plan, and the plan is a function of the episode's initial
state; the observation shows the current state, the time and (v1) the gimbal offset
from the start, but not the initial attitude. Off the expert's path, exactly where
DAgger labels, two episodes can pass one observed state with different plans, and a
memoryless student is fitted to conflicting labels. The first observation is the
smallest memory that makes the expert's action a function of what the student sees.

:class:`FirstObservationPolicy` gives any network policy on ``[obs, first_obs]`` the
``predict`` of a policy on ``obs`` (its memory in SB3's recurrent ``state`` slot), and
:func:`with_first_observation` builds that input; the training env's twin is
:class:`training.vec_env.FirstObservationVecEnv`. No torch here: the memory travels
with the agent to wherever it runs.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

from baselines.policy import Policy

MEMORY_KINDS = ("first_observation",)
"""The memories an agent may have (``memory`` in a training config and in ``agent.json``)."""


def check_memory(value: Any, name: str = "memory") -> str | None:
    """``None`` (memoryless) or one of :data:`MEMORY_KINDS`; ``ValueError`` otherwise."""
    if value is None or value in MEMORY_KINDS:
        return value
    raise ValueError(f"{name}: expected null or one of {list(MEMORY_KINDS)}, got {value!r}")


def with_first_observation(observations: np.ndarray, first: np.ndarray) -> np.ndarray:
    """The student's input ``[obs, first_obs]`` ``(N, 2k)`` float32."""
    return np.concatenate([observations, first], axis=-1).astype(np.float32, copy=False)


def memory_space(space: spaces.Box) -> spaces.Box:
    """The observation space of a student with the first-observation memory."""
    low = np.concatenate([space.low, space.low])
    high = np.concatenate([space.high, space.high])
    return spaces.Box(low, high, dtype=space.dtype)


class FirstObservationPolicy:
    """``predict`` on observations ``(k,)`` or ``(N, k)`` of a policy ``inner`` that acts on
    ``[obs, first_obs]``. ``state`` holds the first observations ``(N, k)``; they are
    taken anew wherever ``episode_start`` is true, and for every env when no state (or
    one of another shape) is handed in, as at an episode's first step."""

    def __init__(self, inner: Policy) -> None:
        self.inner = inner

    def __getattr__(self, name: str) -> Any:
        # metadata, env_mismatch, ... of the wrapped agent
        return getattr(self.inner, name)

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        obs = np.asarray(observation, dtype=np.float32)
        single = obs.ndim == 1
        batch = obs[None] if single else obs
        n = batch.shape[0]
        if state is None or np.shape(state) != obs.shape:
            first = batch.copy()
        else:
            first = np.array(state, dtype=np.float32).reshape(batch.shape)
            if episode_start is not None:
                starts = np.broadcast_to(np.asarray(episode_start, dtype=bool).reshape(-1), (n,))
                first[starts] = batch[starts]
        action, _ = self.inner.predict(
            with_first_observation(batch, first), deterministic=deterministic
        )
        return (action[0] if single else action), (first[0] if single else first)

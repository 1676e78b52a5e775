"""What a student remembers between steps, and the network input built from it.

Two memories, each a fixed function of the episode's observations so far:

* ``first_observation``: the episode's first observation beside the current one. The
  reference acts on its plan, and the plan is a function of the episode's initial
  state; the observation shows the current state, the time and (v1) the gimbal offset
  from the start, but not the initial attitude. Off the expert's path, exactly where
  DAgger labels, two episodes can pass one observed state with different plans, and a
  memoryless student is fitted to conflicting labels. The first observation is the
  smallest memory that makes the expert's action a function of what the student sees.
* ``history``: the last :data:`HISTORY_LENGTH` observations, newest first (at an
  episode's start, copies of its first). Where the task is not Markov in one
  observation (a disturbance torque, an unknown inertia, a stuck gimbal, servo lag)
  the change between observations is what shows it: the privileged teacher's truth
  (:mod:`training.learning.privileged`) has to be inferred from it.

:class:`MemoryPolicy` gives a network policy on the memory's input the ``predict`` of a
policy on plain observations (the memory in SB3's recurrent ``state`` slot);
:class:`training.learning.vec_env.MemoryVecEnv` is its training twin. Both call
:class:`Memory`, so they cannot disagree. No torch here: the memory travels with the
agent to wherever it runs.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

from baselines.policy import Policy

HISTORY_LENGTH = 4
"""Observations the ``history`` memory holds (the current one included)."""

MEMORY_KINDS = ("first_observation", "history")
"""The memories an agent may have (``memory`` in a training config and in ``agent.json``)."""


def check_memory(value: Any, name: str = "memory") -> str | None:
    """``None`` (memoryless) or one of :data:`MEMORY_KINDS`; ``ValueError`` otherwise."""
    if value is None or value in MEMORY_KINDS:
        return value
    raise ValueError(f"{name}: expected null or one of {list(MEMORY_KINDS)}, got {value!r}")


class Memory:
    """One memory kind: its state ``(N, slots, k)`` (float32 observations), how a step
    updates it, and the network input ``(N, slots * k)`` it gives."""

    def __init__(self, kind: str) -> None:
        self.kind = check_memory(kind)
        self.slots = 2 if kind == "first_observation" else HISTORY_LENGTH

    def space(self, space: spaces.Box) -> spaces.Box:
        """The network's observation space for observations of ``space``."""
        return spaces.Box(
            np.tile(space.low, self.slots), np.tile(space.high, self.slots), dtype=space.dtype
        )

    def start(self, obs: np.ndarray) -> np.ndarray:
        """The state at episodes' first observations ``(N, k)``."""
        return np.repeat(np.asarray(obs, dtype=np.float32)[:, None, :], self.slots, axis=1)

    def update(self, state: np.ndarray, obs: np.ndarray, starts: np.ndarray) -> np.ndarray:
        """The state after observing ``obs`` ``(N, k)``; rows where ``starts`` begin anew."""
        obs = np.asarray(obs, dtype=np.float32)
        if self.kind == "first_observation":
            new = state.copy()
            new[:, 0] = obs
        else:
            new = np.concatenate([obs[:, None, :], state[:, :-1]], axis=1)
        new[starts] = self.start(obs[starts])
        return new

    @staticmethod
    def input(state: np.ndarray) -> np.ndarray:
        """The network input ``(N, slots * k)``: slot 0 (the current observation) first."""
        return state.reshape(state.shape[0], -1)


class MemoryPolicy:
    """``predict`` on observations ``(k,)`` or ``(N, k)`` of a policy ``inner`` that acts
    on a :class:`Memory`'s input. ``state`` is the memory ``(N, slots, k)`` (``(slots, k)``
    for one observation); it starts anew where ``episode_start`` is true, and for every
    env when no state (or one of another shape) is handed in, as at a first step."""

    def __init__(self, inner: Policy, kind: str) -> None:
        self.inner = inner
        self.memory = Memory(kind)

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
        shape = (n, self.memory.slots, batch.shape[1])
        if state is None or np.size(state) != np.prod(shape):
            memory = self.memory.start(batch)
        else:
            starts = (
                np.zeros(n, dtype=bool)
                if episode_start is None
                else np.broadcast_to(np.asarray(episode_start, dtype=bool).reshape(-1), (n,))
            )
            memory = self.memory.update(np.asarray(state, np.float32).reshape(shape), batch, starts)
        action, _ = self.inner.predict(self.memory.input(memory), deterministic=deterministic)
        return (action[0] if single else action), (memory[0] if single else memory)

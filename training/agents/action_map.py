"""The action map of a trained agent: how its output in [-1, 1] becomes the env's action.

Every cmg-gym env acts in the hardware's box, ``a_env * max_gimbal_rate`` with ``a_env``
in [-1, 1]^4, and classical policies act there too. The slews need a sliver of it (the
reference's largest gimbal rate in an episode is 0.3-1.5% of the box), so an agent may
carry a map ``a_env = f(a_agent)``, elementwise, odd, monotone, from [-1, 1] onto a part
of [-1, 1]: the agent explores and learns in its own units and the env and its action
space stay the hardware's, so agents and classical policies are evaluated in the same
env. Kinds (:data:`ACTION_MAP_KINDS`), both with ``scale`` s in (0, 1]:

==========  ============================  =================================================
``linear``  ``f(a) = s a``                a smaller box: the full output range is +-s
``cubic``   ``f(a) = s a + (1 - s) a^3``  slope s at 0 (the resolution of ``linear`` near
                                          zero), reaching 1 at 1: the full rate limit stays
                                          at the edge (for large errors, or a saturated
                                          unloading), derivative ``s + 3 (1 - s) a^2 > 0``
==========  ============================  =================================================

Why a cubic and not an exponential or ``sinh`` map: a polynomial is three float32
multiplies and one add, the same op sequence in numpy, in the compiled actor and in the
ONNX graph, so the three agree to the bit; ``exp``/``sinh`` differ by ulps between libm,
numba and ONNX Runtime. Its inverse has a closed form (:meth:`ActionMap.inverse`): an
expert's actions in the agent's units, the labels of a student that acts through a map.

Recorded in ``agent.json`` as ``"action_map": {"kind": ..., "scale": ...}``; an agent
without one has the identity map (``linear`` with scale 1, bit for bit: ``1.0 * a`` is
``a`` in float32), which is every agent trained before maps existed. The map is applied
after the actor's squashing or clipping to the box, and its result is clipped to
[-1, 1] again (``s + (1 - s)`` can round one ulp above 1 in float32).

This module is torch-free: :class:`ActionMapWrapper` is a Gymnasium ``ActionWrapper``
(the RL Zoo's ``env_wrapper``: ``training.agents.action_map.ActionMapWrapper``); the SB3
``VecEnv`` wrapper is :class:`training.learning.vec_env.ActionMapVecEnv`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

ACTION_MAP_KINDS = ("linear", "cubic")
"""The map kinds an agent may record."""
ACTION_MAP_CODES = {"identity": 0, "linear": 1, "cubic": 2}
"""The compiled actor's code for each map (0: no map, the output is the actor's)."""
ZOO_WRAPPER = "training.agents.action_map.ActionMapWrapper"
"""The name of :class:`ActionMapWrapper` as an RL Zoo ``env_wrapper``."""


@dataclass(frozen=True)
class ActionMap:
    """``a_env = f(a_agent)`` of one kind and scale (see the module docstring)."""

    kind: str = "linear"
    scale: float = 1.0

    def __post_init__(self) -> None:
        check_action_map({"kind": self.kind, "scale": self.scale}, "action_map")
        object.__setattr__(self, "scale", float(self.scale))

    @property
    def is_identity(self) -> bool:
        """Scale 1: ``f(a) = a`` for both kinds (bit for bit in float32)."""
        return self.scale == 1.0

    @property
    def code(self) -> int:
        """The compiled actor's code (:data:`ACTION_MAP_CODES`)."""
        return 0 if self.is_identity else ACTION_MAP_CODES[self.kind]

    @property
    def scale32(self) -> np.float32:
        """``s`` as float32, as every implementation multiplies by it."""
        return np.float32(self.scale)

    @property
    def cubic32(self) -> np.float32:
        """``1 - s`` as float32 (the cubic coefficient; 0 for ``linear``)."""
        return np.float32(1.0 - self.scale) if self.kind == "cubic" else np.float32(0.0)

    @property
    def lipschitz(self) -> float:
        """The largest slope of ``f`` on [-1, 1]: ``s`` (linear), ``3 - 2 s`` (cubic)."""
        return self.scale if self.kind == "linear" else 3.0 - 2.0 * self.scale

    def apply(self, a: np.ndarray) -> np.ndarray:
        """``clip(f(clip(a, -1, 1)), -1, 1)`` as float32, in the compiled actor's order of
        operations (``s * a``; ``a * (s + (1 - s) * (a * a))``)."""
        x = np.clip(np.asarray(a, dtype=np.float32), np.float32(-1.0), np.float32(1.0))
        if self.is_identity:
            return x
        if self.kind == "linear":
            y = self.scale32 * x
        else:
            y = x * (self.scale32 + self.cubic32 * (x * x))
        return np.clip(y, np.float32(-1.0), np.float32(1.0))

    def inverse(self, y: np.ndarray) -> np.ndarray:
        """The agent's output that :meth:`apply` maps to ``y`` (float64): an expert's
        env action in the agent's units, for a student's labels. ``linear``:
        ``clip(y / s, -1, 1)`` (an action beyond the map's range ``+-s`` becomes the edge);
        ``cubic``: the one real root of ``(1 - s) x^3 + s x = y``, by the hyperbolic form
        of Cardano's formula (no cancellation near 0, where the actions are), then one
        Newton step; ``y`` clipped to [-1, 1] first."""
        y = np.clip(np.asarray(y, dtype=np.float64), -1.0, 1.0)
        s = self.scale
        if self.is_identity:
            return y
        if self.kind == "linear":
            return np.clip(y / s, -1.0, 1.0)
        c = 1.0 - s
        # x^3 + p x = q with p = s / c > 0: x = 2 sqrt(p/3) sinh(asinh(3 q / (2 p) sqrt(3/p)) / 3)
        p, q = s / c, y / c
        r = 2.0 * np.sqrt(p / 3.0)
        x = r * np.sinh(np.arcsinh(1.5 * q / p * np.sqrt(3.0 / p)) / 3.0)
        x = x - (c * x**3 + s * x - y) / (3.0 * c * x**2 + s)
        return np.clip(x, -1.0, 1.0)

    def to_json(self) -> dict[str, Any]:
        """``{"kind": ..., "scale": ...}`` as ``agent.json`` and ``run.json`` hold it."""
        return {"kind": self.kind, "scale": self.scale}


def check_action_map(data: Any, where: str) -> dict[str, Any]:
    """``data`` checked as an action map's JSON (``{"kind", "scale"}``); a one-line
    ``ValueError`` starting with ``where`` (the file and field) otherwise."""
    if not isinstance(data, dict):
        raise ValueError(f"{where}: must be an object {{'kind': ..., 'scale': ...}}, got {data!r}")
    unknown = sorted(set(data) - {"kind", "scale"})
    if unknown:
        raise ValueError(f"{where}: unknown field(s) {unknown}; known: kind, scale")
    kind = data.get("kind")
    if kind not in ACTION_MAP_KINDS:
        raise ValueError(f"{where}.kind: must be one of {list(ACTION_MAP_KINDS)}, got {kind!r}")
    scale = data.get("scale")
    if (
        isinstance(scale, (bool, np.bool_))
        or not isinstance(scale, (int, float, np.integer, np.floating))
        or not math.isfinite(float(scale))
        or not 0.0 < float(scale) <= 1.0
    ):
        raise ValueError(f"{where}.scale: must be a number in (0, 1], got {scale!r}")
    return {"kind": kind, "scale": float(scale)}


IDENTITY = ActionMap("linear", 1.0)
"""The map of an agent that records none."""


def parse_action_map(data: Any, where: str) -> ActionMap:
    """The map ``data`` describes: ``None`` (the identity), an :class:`ActionMap`, or its
    JSON ``{"kind": ..., "scale": ...}``; ``ValueError`` starting with ``where``."""
    if data is None:
        return IDENTITY
    if isinstance(data, ActionMap):
        return data
    return ActionMap(**check_action_map(data, where))


def action_map_json(action_map: ActionMap | None) -> dict[str, Any] | None:
    """What a run records: ``None`` for the identity, else the map's JSON."""
    if action_map is None or action_map.is_identity:
        return None
    return action_map.to_json()


class ActionMapWrapper(gym.ActionWrapper):
    """One env whose action is the agent's ``a_agent``, mapped to ``f(a_agent)``.

    ``kind`` and ``scale`` as in :class:`ActionMap` (keyword arguments, so that an RL
    Zoo ``env_wrapper`` entry can set them). The action space stays the env's: a map
    sends [-1, 1] into [-1, 1]. Wrap it outside a residual wrapper: the map shapes the
    agent's output, the correction, before the residual adds it to its base.
    """

    def __init__(self, env: gym.Env, kind: str = "linear", scale: float = 1.0) -> None:
        super().__init__(env)
        self.action_map = ActionMap(kind, scale)
        space = env.action_space
        if not (
            isinstance(space, gym.spaces.Box)
            and np.all(space.low == -1.0)
            and np.all(space.high == 1.0)
        ):
            raise ValueError(f"action_map: needs an action space [-1, 1]^n, got {space}")

    def action(self, action: Any) -> np.ndarray:
        """``f(action)`` (float32, clipped to [-1, 1])."""
        return self.action_map.apply(action)

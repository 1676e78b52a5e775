"""``SB3VecEnv``: Stable-Baselines3's ``VecEnv`` over the native batched ``CMGSlewVectorEnv``.

SB3 steps its vectorized envs with its own contract, not Gymnasium's ``VectorEnv``:
``reset()`` returns observations only, ``step_wait()`` returns
``(obs, rewards, dones, infos)`` with one info dict per env, an ended env is reset
in the same step and its last observation is in ``info["terminal_observation"]``.
This adapter runs the batched env in ``SAME_STEP`` autoreset mode, which has exactly
those semantics, so all sub-envs still advance in one compiled kernel call.
:class:`MemoryVecEnv` and :class:`ActionMapVecEnv` are the training wrappers of agents
with a memory and with an action map.
:class:`MixtureVecEnv` puts several of them side by side: RL over a mixture of tasks.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.running_mean_std import RunningMeanStd
from stable_baselines3.common.vec_env.base_vec_env import (
    VecEnv,
    VecEnvIndices,
    VecEnvStepReturn,
    VecEnvWrapper,
)

import cmg_gym  # noqa: F401  (registers the env ids)
from training.agents.action_map import ActionMap
from training.agents.memory import Memory

ENV_ID = "CMGSlew-v0"
"""The default env id (every cmg-gym env id with a native batched twin works)."""


class _KernelVecEnv(VecEnv):
    """What :class:`SB3VecEnv` and :class:`MixtureVecEnv` share: sub-envs that are rows of
    batched kernels (``_blocks``: each batched env and the sub-envs it holds), not wrapped
    Gymnasium envs, whose attributes and methods are their batched env's, and that render
    nothing."""

    def __init__(self, num_envs: int, observation_space: Any, action_space: Any) -> None:
        super().__init__(num_envs, observation_space, action_space)
        self.metadata = {"render_modes": []}
        self.render_mode = None

    def env_is_wrapped(
        self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None
    ) -> list[bool]:
        return [False for _ in self._get_indices(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [None for _ in range(self.num_envs)]

    def _blocks(self) -> list[tuple[Any, slice]]:
        """The batched envs and the sub-envs each one holds, in order."""
        raise NotImplementedError

    def _batched_env_of(self, i: int) -> Any:
        for venv, sl in self._blocks():
            if sl.start <= i < sl.stop:
                return venv
        raise IndexError(i)

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """Each requested sub-env's batched env's attribute (its sub-envs share it)."""
        return [getattr(self._batched_env_of(i), attr_name) for i in self._get_indices(indices)]

    def env_method(
        self, method_name: str, *method_args: Any, indices: VecEnvIndices = None, **method_kwargs
    ) -> list[Any]:
        """Call a method of each batched env once; its result per requested sub-env."""
        results = {id(venv): getattr(venv, method_name)(*method_args, **method_kwargs)
                   for venv, _ in self._blocks()}  # fmt: skip
        return [results[id(self._batched_env_of(i))] for i in self._get_indices(indices)]


class SB3VecEnv(_KernelVecEnv):
    """``num_envs`` envs of ``env_id`` (default CMGSlew-v0) in one batched kernel, with
    SB3's ``VecEnv`` API (through the env id's native batched twin).

    Keyword arguments are the env's (``scenario``, ``dt``, reward weights, ...). Seeding follows SB3: ``seed(s)`` makes the next ``reset()`` seed sub-env ``i``
    with ``s + i``, which reproduces ``gymnasium.make("CMGSlew-v0").reset(seed=s + i)``.
    Each info dict holds ``TimeLimit.truncated``; at an episode end also
    ``terminal_observation``, ``is_success``, ``attitude_error_deg`` and
    ``singularity_measure`` of the final state.
    """

    def __init__(self, num_envs: int = 1, env_id: str = ENV_ID, **env_kwargs: Any) -> None:
        self.venv = gym.make_vec(
            env_id,
            num_envs=num_envs,
            vectorization_mode="vector_entry_point",
            autoreset_mode=AutoresetMode.SAME_STEP,
            **env_kwargs,
        )
        self.env_id = env_id
        self.env_kwargs = dict(env_kwargs)
        super().__init__(
            num_envs, self.venv.single_observation_space, self.venv.single_action_space
        )
        self._actions: np.ndarray | None = None

    @property
    def config(self) -> Any:
        """The validated :class:`cmg_gym.config.SlewConfig` shared by all sub-envs."""
        return self.venv.config

    def reset(self) -> np.ndarray:
        seeds = self._seeds
        seed: list[int | None] | None = None if all(s is None for s in seeds) else list(seeds)
        # Options are per env in SB3; the batched env takes them stacked.
        options = None
        if any(self._options):
            keys = set().union(*self._options)
            if any(set(o) != keys for o in self._options):
                raise ValueError("options: every sub-env needs the same reset option keys")
            options = {k: np.stack([np.asarray(o[k]) for o in self._options]) for k in keys}
        obs, infos = self.venv.reset(seed=seed, options=options)
        self.reset_infos = [{} for _ in range(self.num_envs)]
        self._reset_seeds()
        self._reset_options()
        return obs.copy()

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self) -> VecEnvStepReturn:
        if self._actions is None:
            raise RuntimeError("step_wait: call step_async() first")
        # SB3 clips actions to the box itself; clip here too so that any caller is safe.
        shape = (self.num_envs, *self.action_space.shape)
        actions = np.clip(self._actions.reshape(shape), -1.0, 1.0)
        self._actions = None
        obs, rewards, terminated, truncated, infos = self.venv.step(actions)
        dones = terminated | truncated
        time_limit = truncated & ~terminated
        out: list[dict[str, Any]] = [{"TimeLimit.truncated": bool(t)} for t in time_limit]
        if dones.any():
            final_obs = infos["final_obs"]
            final = infos["final_info"]
            for i in np.flatnonzero(dones):
                out[i]["terminal_observation"] = final_obs[i]
                out[i]["is_success"] = bool(final["is_success"][i])
                out[i]["attitude_error_deg"] = float(final["attitude_error_deg"][i])
                out[i]["singularity_measure"] = float(final["singularity_measure"][i])
        return obs, rewards.astype(np.float32), dones, out

    def close(self) -> None:
        self.venv.close()

    def _blocks(self) -> list[tuple[Any, slice]]:
        return [(self.venv, slice(0, self.num_envs))]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        raise AttributeError(
            f"set_attr({attr_name!r}): the sub-envs of SB3VecEnv share one batched env; "
            "build a new SB3VecEnv with other keyword arguments instead"
        )


class MemoryVecEnv(VecEnvWrapper):
    """Observations as a :class:`training.agents.memory.Memory` of ``kind`` gives them to the
    network (the training env of :class:`training.agents.memory.MemoryPolicy`); a
    ``terminal_observation`` info is the ended episode's input at its last step."""

    def __init__(self, venv: VecEnv, kind: str) -> None:
        self.memory = Memory(kind)
        super().__init__(venv, observation_space=self.memory.space(venv.observation_space))
        self.state: np.ndarray | None = None

    def reset(self) -> np.ndarray:
        self.state = self.memory.start(self.venv.reset())
        return self.memory.input(self.state)

    def step_wait(self) -> VecEnvStepReturn:
        obs, rewards, dones, infos = self.venv.step_wait()
        assert self.state is not None, "step before reset"
        ended = np.flatnonzero(dones)
        if ended.size:
            last = np.stack([infos[i]["terminal_observation"] for i in ended])
            final = self.memory.update(self.state[ended], last, np.zeros(ended.size, bool))
            for j, i in enumerate(ended):
                infos[i]["terminal_observation"] = self.memory.input(final[j : j + 1])[0]
        # SB3 autoresets: where an episode ended, obs is the next episode's first
        self.state = self.memory.update(self.state, obs, dones)
        return self.memory.input(self.state), rewards, dones, infos


class ActionMapVecEnv(VecEnvWrapper):
    """Actions in the agent's units, mapped to the env's by an
    :class:`~training.agents.action_map.ActionMap` (the training env of an agent with a
    map: SB3 learns ``a_agent``, the env below steps ``f(a_agent)``, exactly the float32
    actions the compiled actor gives at inference). The action space stays the env's.
    Wrap it outside a :class:`~training.learning.residual.ResidualVecEnv`: the map shapes
    the correction."""

    def __init__(self, venv: VecEnv, action_map: ActionMap) -> None:
        space = venv.action_space
        if not (np.all(space.low == -1.0) and np.all(space.high == 1.0)):
            raise ValueError(f"action_map: needs an action space [-1, 1]^n, got {space}")
        super().__init__(venv)
        self.action_map = action_map

    def step_async(self, actions: np.ndarray) -> None:
        self.venv.step_async(self.action_map.apply(actions))

    def reset(self) -> np.ndarray:
        return self.venv.reset()

    def step_wait(self) -> VecEnvStepReturn:
        return self.venv.step_wait()


class MixtureVecEnv(_KernelVecEnv):
    """Several :class:`SB3VecEnv` of one env id side by side as one SB3 ``VecEnv``: RL
    over a mixture of tasks (each part its own env kwargs, e.g. a task family's levels),
    every step one kernel call per part. Sub-env ``i`` is part ``j``'s sub-env ``i -
    offset_j``; ``seed(s)`` seeds sub-env ``i`` with ``s + i`` across the parts, as one
    ``SB3VecEnv`` does, so the mixture's episodes are those of single envs with their
    part's kwargs. The parts must share the observation's shape and dtype (not its
    bounds: a horizon moves those of the time features) and the action space; the
    mixture's observation space is the first part's."""

    def __init__(self, parts: Sequence[SB3VecEnv]) -> None:
        if not parts:
            raise ValueError("tasks: a mixture needs at least one part")
        first = parts[0]
        for p in parts[1:]:
            a, b = p.observation_space, first.observation_space
            # the bounds may differ (a horizon's time features), the network's input may not
            if a.shape != b.shape or a.dtype != b.dtype or p.action_space != first.action_space:
                raise ValueError(
                    f"tasks: every task needs the same spaces; {p.env_kwargs} has "
                    f"{a.shape} {a.dtype} -> {p.action_space}, {first.env_kwargs} "
                    f"{b.shape} {b.dtype} -> {first.action_space}"
                )
        self.parts = list(parts)
        self.slices = []
        lo = 0
        for p in self.parts:
            self.slices.append(slice(lo, lo + p.num_envs))
            lo += p.num_envs
        super().__init__(lo, first.observation_space, first.action_space)

    @classmethod
    def of_tasks(
        cls, n_envs: int, env_id: str, env_kwargs: dict[str, Any], tasks: Sequence[dict[str, Any]]
    ) -> MixtureVecEnv:
        """``n_envs`` sub-envs split as evenly as possible over ``tasks`` (env kwargs laid
        over ``env_kwargs``; the first tasks take the remainder)."""
        if n_envs < len(tasks):
            raise ValueError(f"tasks: n_envs {n_envs} cannot cover {len(tasks)} tasks")
        sizes = [n_envs // len(tasks) + (j < n_envs % len(tasks)) for j in range(len(tasks))]
        return cls([SB3VecEnv(n, env_id=env_id, **{**env_kwargs, **t})
                    for n, t in zip(sizes, tasks, strict=True)])  # fmt: skip

    @property
    def config(self) -> Any:
        """The first part's :class:`cmg_gym.config.SlewConfig` (the nominal task's, when
        it comes first)."""
        return self.parts[0].config

    def reset(self) -> np.ndarray:
        for p, sl in zip(self.parts, self.slices, strict=True):
            p._seeds, p._options = list(self._seeds[sl]), list(self._options[sl])
        obs = np.concatenate([p.reset() for p in self.parts])
        self.reset_infos = [{} for _ in range(self.num_envs)]
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        actions = np.asarray(actions).reshape((self.num_envs, *self.action_space.shape))
        for p, sl in zip(self.parts, self.slices, strict=True):
            p.step_async(actions[sl])

    def step_wait(self) -> VecEnvStepReturn:
        out = [p.step_wait() for p in self.parts]
        infos = [info for o in out for info in o[3]]
        return (
            np.concatenate([o[0] for o in out]),
            np.concatenate([o[1] for o in out]),
            np.concatenate([o[2] for o in out]),
            infos,
        )

    def close(self) -> None:
        for p in self.parts:
            p.close()

    def _blocks(self) -> list[tuple[Any, slice]]:
        return [(p.venv, sl) for p, sl in zip(self.parts, self.slices, strict=True)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        raise AttributeError(
            f"set_attr({attr_name!r}): the sub-envs of a mixture share their parts' batched "
            "envs; build a new mixture with other keyword arguments instead"
        )


class FrozenRunningMeanStd(RunningMeanStd):
    """``VecNormalize``'s observation statistics, held where they are: ``update`` does
    nothing (``freeze_obs_normalization``). A student's statistics come from its
    expert's states with a floor on each feature's spread
    (:func:`training.learning.imitation.normalization_of`); running statistics would
    shrink the spread of the features the expert hardly varies and amplify them in the
    student's input."""

    @classmethod
    def of(cls, rms: RunningMeanStd) -> FrozenRunningMeanStd:
        out = cls(shape=rms.mean.shape)
        out.mean, out.var, out.count = rms.mean.copy(), rms.var.copy(), rms.count
        return out

    def update(self, arr: np.ndarray) -> None:
        return None

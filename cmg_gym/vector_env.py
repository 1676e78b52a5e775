"""``CMGSlewVectorEnv`` and ``CMGSlewV1VectorEnv``: the native batched twins of
``CMGSlew-v0`` and ``CMGSlew-v1`` (Gymnasium's vector bookkeeping: seeds per sub-env,
autoreset modes; a step is :class:`cmg_gym.core.SlewBatch`'s).

All sub-envs advance in one compiled SIMD call of :func:`cmg_gym.kernel.step` (the
same kernel as the single env; from 256 envs it threads over the batch when that
measures faster, with the same results either way). Sub-env
``i`` owns a generator seeded with ``seed + i``, so it reproduces
``CMGSlewEnv.reset(seed=seed + i)`` followed by its own unseeded resets.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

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


class CMGSlewVectorEnv(ConfigProperties, VectorEnv):
    """``num_envs`` CMGSlew-v0 spacecraft stepped together; see :class:`cmg_gym.env.CMGSlewEnv`.

    Takes the same keyword arguments as the single env, plus ``num_envs`` and
    ``autoreset_mode`` (``AutoresetMode.NEXT_STEP``, Gymnasium's default, or
    ``AutoresetMode.SAME_STEP``). ``info`` holds the single env's keys as arrays with
    a leading env axis (``reward_terms`` as a dict of arrays); ``is_success`` is
    filled where an episode ended, marked by the boolean mask ``_is_success``. In
    ``SAME_STEP`` mode the observation of an ended env is already its next
    episode's first one; the last one is in ``info["final_obs"]`` (mask
    ``_final_obs``) and its end-of-episode info in ``info["final_info"]``.
    """

    metadata = {
        "render_modes": [],
        "autoreset_mode": AutoresetMode.NEXT_STEP,
    }
    config_class: type[SlewConfig] = SlewConfig

    def __init__(
        self,
        num_envs: int = 1,
        scenario: str = "paper",
        spacecraft: Spacecraft | None = None,
        cluster: CMGCluster | None = None,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        render_mode: str | None = None,
        **kwargs: Any,
    ) -> None:
        if (
            isinstance(num_envs, bool)
            or not isinstance(num_envs, (int, np.integer))
            or num_envs < 1
        ):
            raise ValueError(f"num_envs: must be an integer >= 1, got {num_envs!r}")
        if render_mode is not None:
            raise ValueError("render_mode: the batched env does not render; use CMGSlewEnv")
        mode = AutoresetMode(autoreset_mode)
        if mode not in (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP):
            raise ValueError(f"autoreset_mode: NEXT_STEP or SAME_STEP, got {mode}")
        self.metadata = {**self.metadata, "autoreset_mode": mode}
        self.config = make_config(
            self.config_class,
            {
                "scenario": scenario,
                "spacecraft": spacecraft if spacecraft is not None else Spacecraft(),
                "cluster": cluster if cluster is not None else CMGCluster(),
                **kwargs,
            },
        )
        self.num_envs = int(num_envs)
        self.render_mode = None
        low, high = self.config.observation_bounds
        self.single_observation_space = spaces.Box(low, high, dtype=np.float32)
        self.single_action_space = spaces.Box(-1.0, 1.0, shape=(4,), dtype=np.float32)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._batch = SlewBatch(self.config, self.num_envs)
        self._rngs: list[np.random.Generator] | None = None
        self._autoreset = np.zeros(self.num_envs, dtype=bool)
        self._started = False

    @property
    def target_quaternion(self) -> np.ndarray:
        """Each sub-env's current target attitude, ``(num_envs, 4)``."""
        return self._batch.q_target.copy()

    # -- reset ---------------------------------------------------------------

    def _seeds(self, seed: int | list[int | None] | None) -> list[int | None] | None:
        """The sub-envs' seeds (``seed + i``, or a list of N), checked; None keeps the
        generators as they are."""
        n = self.num_envs
        if seed is None:
            return None
        if isinstance(seed, (list, tuple, np.ndarray)):
            seeds = list(seed)
            if len(seeds) != n:
                raise ValueError(f"seed: expected {n} seeds, got {len(seeds)}")
            return [check_seed(s, f"seed[{i}]") for i, s in enumerate(seeds)]
        first = check_seed(seed)
        return [first + i for i in range(n)]

    def _reset_envs(self, idx: np.ndarray, options: dict[str, np.ndarray] | None = None) -> None:
        """Draw new episodes for sub-envs ``idx`` from their generators, with (checked)
        reset options: an ``(N, k)`` option gives sub-env i its row i."""
        assert self._rngs is not None
        if len(idx) == 0:  # e.g. an all-False reset_mask
            return
        if options:
            options = {
                k: (v[idx] if v.ndim == 2 else v) for k, v in options.items() if k != "reset_mask"
            }
        x, qt = self.config.initial_states([self._rngs[i] for i in idx], options)
        self._batch.reset(idx, x, qt, self._rngs)

    def reset(
        self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        # Everything is checked before a generator is reseeded or drawn from.
        checked = self.config.check_reset_options(options, num_envs=self.num_envs)
        seeds = self._seeds(seed)
        if seeds is not None or self._rngs is None:
            seeds = seeds if seeds is not None else [None] * self.num_envs
            self._rngs = [seeding.np_random(s)[0] for s in seeds]
        mask = None if not checked else checked.get("reset_mask")
        idx = np.arange(self.num_envs) if mask is None else np.flatnonzero(mask)
        self._reset_envs(idx, checked)
        self._autoreset[idx] = False
        self._started = True
        return self._batch.obs, self._batch.info()

    # -- step ----------------------------------------------------------------

    def step(
        self, actions: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        if not self._started:
            raise RuntimeError("step: call reset() before step()")
        a = check_actions(actions, (self.num_envs, 4))
        batch = self._batch
        mode = self.metadata["autoreset_mode"]
        # NEXT_STEP: envs that ended last step start anew and ignore this action.
        restart = self._autoreset if mode == AutoresetMode.NEXT_STEP else None
        if restart is not None and not restart.any():
            restart = None
        out = batch.step(a, hold=restart)
        rewards = out.reward.copy()
        terminated, truncated = np.array(out.terminated), np.array(out.truncated)
        done = terminated | truncated
        obs = batch.obs
        infos = batch.info(reward_terms=out.reward_terms, done=done)
        if restart is not None:
            idx = np.flatnonzero(restart)
            self._reset_envs(idx)
            for key, val in batch.info(idx).items():
                if isinstance(val, dict):
                    for k2, v2 in val.items():
                        infos[key][k2][idx] = v2
                else:
                    infos[key][idx] = val
            obs = obs.copy()
            obs[idx] = batch.obs[idx]
        if mode == AutoresetMode.NEXT_STEP:
            self._autoreset = done
            return obs, rewards, terminated, truncated, infos
        if done.any():
            idx = np.flatnonzero(done)
            infos["final_obs"] = obs.copy()
            infos["_final_obs"] = done.copy()
            infos["final_info"] = {k: v for k, v in infos.items() if not k.startswith("final")}
            infos["_final_info"] = done.copy()
            self._reset_envs(idx)
            obs = obs.copy()
            obs[idx] = batch.obs[idx]
        return obs.copy(), rewards, terminated, truncated, infos

    def close_extras(self, **kwargs: Any) -> None:
        self._started = False


class CMGSlewV1VectorEnv(CMGSlewVectorEnv):
    """``num_envs`` CMGSlew-v1 spacecraft stepped together; see :class:`cmg_gym.env.CMGSlewV1Env`
    (the same keyword arguments, plus those of :class:`CMGSlewVectorEnv`)."""

    config_class = SlewConfigV1

"""``CMGSlewVectorEnv``: the native batched twin of ``CMGSlew-v0``.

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

from cmg_gym import kernel as K
from cmg_gym import layout as L
from cmg_gym import transition
from cmg_gym.config import (
    ConfigProperties,
    SlewConfig,
    SlewConfigV1,
    check_actions,
    check_seed,
    make_config,
    pack_states,
)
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
        self._model = self.config.kernel_model
        n = self.num_envs
        self._rngs: list[np.random.Generator] | None = None
        self._x = np.zeros((n, L.STATE_SIZE))
        self._x_spare = np.zeros((n, L.STATE_SIZE))  # the kernel writes new states here
        self._qt = np.zeros((n, 4))
        self._steps = np.zeros(n, dtype=np.int64)
        self._autoreset = np.zeros(n, dtype=bool)
        self._y = np.zeros((n, L.OUT_SIZE))
        self._obs = np.zeros((n, len(low)), dtype=np.float32)
        # v1: each episode's initial gimbal angles and the previous step's action
        self._sigma0 = np.zeros((n, 4))
        self._prev = np.zeros((n, 4))
        self._started = False

    @property
    def target_quaternion(self) -> np.ndarray:
        """Each sub-env's current target attitude, ``(num_envs, 4)``."""
        return self._qt.copy()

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
        rows = None
        if options:
            rows = [
                {k: (v[i] if v.ndim == 2 else v) for k, v in options.items() if k != "reset_mask"}
                for i in idx
            ]
        x, qt = pack_states(
            [
                self.config.initial_condition(self._rngs[i], None if rows is None else rows[j])
                for j, i in enumerate(idx)
            ]
        )
        y, obs = K.measure(x, qt, np.zeros(len(idx)), model=self._model)
        if self.config.version == 1:
            self._sigma0[idx] = x[:, L.SIGMA]
            self._prev[idx] = 0.0
            f = transition.v1_features(self.config, y, x[:, L.SIGMA])
            obs = transition.v1_observation(self.config, y, obs, f, np.zeros((len(idx), 4)))
        self._x[idx], self._qt[idx], self._steps[idx] = x, qt, 0
        # Copy on write: earlier observations and infos handed out are views of these.
        self._y, self._obs = self._y.copy(), self._obs.copy()
        self._y[idx], self._obs[idx] = y, obs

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
        return self._obs, self._infos(self._y, self._steps)

    # -- step ----------------------------------------------------------------

    def step(
        self, actions: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        if not self._started:
            raise RuntimeError("step: call reset() before step()")
        a = check_actions(actions, (self.num_envs, 4))
        cfg = self.config
        steps = self._steps + 1
        x_new, y, obs = K.step(
            self._x, a, self._qt, steps * cfg.dt, model=self._model, out=self._x_spare
        )
        if cfg.version == 1:
            applied = np.clip(a, -1.0, 1.0).astype(np.float64)
            f = transition.v1_features(cfg, y, self._sigma0)
            out = transition.v1_outcome(cfg, y, f, steps, applied, self._prev)
            obs = transition.v1_observation(cfg, y, obs, f, applied)
            self._prev = applied
        mode = self.metadata["autoreset_mode"]
        restart = self._autoreset if mode == AutoresetMode.NEXT_STEP else None
        if restart is not None and restart.any():
            # NEXT_STEP: envs that ended last step start anew and ignore this action.
            keep = ~restart
            y = np.where(keep[:, None], y, self._y)
            obs = np.where(keep[:, None], obs, self._obs)
            steps = np.where(keep, steps, 0)
        if cfg.version == 0:
            out = transition.outcome(cfg, y, steps)
        rewards, terminated, truncated = out.reward.copy(), out.terminated, out.truncated
        if restart is not None and restart.any():
            rewards[restart] = 0.0
            terminated = terminated & keep
            truncated = truncated & keep
        done = terminated | truncated
        # Two state buffers in turn (neither is handed out); envs restarting below get
        # their new state from _reset_envs.
        self._x_spare, self._x = self._x, x_new
        self._y, self._obs, self._steps = y, obs, steps
        infos = self._infos(y, steps, done, out.reward_terms)
        if restart is not None and restart.any():
            idx = np.flatnonzero(restart)
            self._reset_envs(idx)
            reset_info = self._infos(self._y[idx], self._steps[idx], sigma0=self._sigma0[idx])
            for key, val in reset_info.items():
                if isinstance(val, dict):
                    for k2, v2 in val.items():
                        infos[key][k2][idx] = v2
                else:
                    infos[key][idx] = val
            obs = obs.copy()
            obs[idx] = self._obs[idx]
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
            obs[idx] = self._obs[idx]
        return obs.copy(), rewards, terminated, truncated, infos

    def _infos(
        self,
        y: np.ndarray,
        steps: np.ndarray,
        done: np.ndarray | None = None,
        reward_terms: dict[str, np.ndarray] | None = None,
        sigma0: np.ndarray | None = None,
    ) -> dict[str, Any]:
        if reward_terms is None:  # a reset
            sigma0 = self._sigma0 if sigma0 is None else sigma0
            reward_terms = transition.reset_terms(self.config, y, sigma0)
        else:
            reward_terms = dict(reward_terms)  # the restart rows are written below
        infos = transition.info(y, steps * self.config.dt, reward_terms)
        if done is not None and done.any():
            infos["is_success"] = transition.is_success(self.config, y) & done
            infos["_is_success"] = done.copy()
        return infos

    def close_extras(self, **kwargs: Any) -> None:
        self._started = False


class CMGSlewV1VectorEnv(CMGSlewVectorEnv):
    """``num_envs`` CMGSlew-v1 spacecraft stepped together; see :class:`cmg_gym.env.CMGSlewV1Env`
    (the same keyword arguments, plus those of :class:`CMGSlewVectorEnv`)."""

    config_class = SlewConfigV1

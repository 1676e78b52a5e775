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
from cmg_gym.config import ConfigProperties, SlewConfig, check_actions, pack_states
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
        self.config = SlewConfig(
            scenario=scenario,
            spacecraft=spacecraft if spacecraft is not None else Spacecraft(),
            cluster=cluster if cluster is not None else CMGCluster(),
            **kwargs,
        )
        self.num_envs = int(num_envs)
        self.render_mode = None
        low, high = self.config.observation_bounds
        self.single_observation_space = spaces.Box(low, high, dtype=np.float32)
        self.single_action_space = spaces.Box(-1.0, 1.0, shape=(4,), dtype=np.float32)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        cfg = self.config
        self._inertia = cfg.spacecraft.inertia
        self._inertia_inv = cfg.spacecraft.inertia_inv
        self._p = cfg.kernel_params
        n = self.num_envs
        self._rngs: list[np.random.Generator] | None = None
        self._x = np.zeros((n, K.STATE_SIZE))
        self._x_spare = np.zeros((n, K.STATE_SIZE))  # the kernel writes new states here
        self._qt = np.zeros((n, 4))
        self._steps = np.zeros(n, dtype=np.int64)
        self._autoreset = np.zeros(n, dtype=bool)
        self._y = np.zeros((n, K.OUT_SIZE))
        self._obs = np.zeros((n, K.OBS_SIZE), dtype=np.float32)
        self._started = False

    @property
    def target_quaternion(self) -> np.ndarray:
        """Each sub-env's current target attitude, ``(num_envs, 4)``."""
        return self._qt.copy()

    # -- reset ---------------------------------------------------------------

    def _seed(self, seed: int | list[int | None] | None) -> None:
        n = self.num_envs
        if seed is None:
            seeds: list[int | None] = [None] * n
        elif isinstance(seed, (int, np.integer)):
            seeds = [int(seed) + i for i in range(n)]
        else:
            seeds = list(seed)
            if len(seeds) != n:
                raise ValueError(f"seed: expected {n} seeds, got {len(seeds)}")
        if seed is None and self._rngs is not None:
            return
        self._rngs = [seeding.np_random(s)[0] for s in seeds]

    def _options_for(self, options: dict[str, Any] | None, i: int) -> dict[str, Any] | None:
        """Sub-env ``i``'s reset options: row ``i`` of stacked ``(N, k)`` values, or the value
        itself; the config validates them (unknown keys included)."""
        if not options:
            return None
        out = {}
        for key, value in options.items():
            if key == "reset_mask" or value is None:
                continue
            arr = np.asarray(value, dtype=np.float64)
            out[key] = arr[i] if arr.ndim == 2 else arr
        return out

    def _reset_envs(self, idx: np.ndarray, options: dict[str, Any] | None = None) -> None:
        """Draw new episodes for sub-envs ``idx``; validates everything before writing."""
        assert self._rngs is not None
        if len(idx) == 0:  # e.g. an all-False reset_mask
            return
        x, qt = pack_states(
            [
                self.config.initial_condition(self._rngs[i], self._options_for(options, int(i)))
                for i in idx
            ]
        )
        y, obs = K.measure(x, qt, np.zeros(len(idx)), self._inertia, self._p)
        self._x[idx], self._qt[idx], self._steps[idx] = x, qt, 0
        # Copy on write: earlier observations and infos handed out are views of these.
        self._y, self._obs = self._y.copy(), self._obs.copy()
        self._y[idx], self._obs[idx] = y, obs

    def reset(
        self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        self._seed(seed)
        mask = None if not options else options.get("reset_mask")
        if mask is None:
            idx = np.arange(self.num_envs)
        else:
            mask = np.asarray(mask, dtype=bool)
            if mask.shape != (self.num_envs,):
                raise ValueError(f"options['reset_mask']: expected shape ({self.num_envs},)")
            idx = np.flatnonzero(mask)
        self._reset_envs(idx, options)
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
        time = steps * cfg.dt
        x_new, y, obs = K.step(
            self._x, a, self._qt, time, cfg.substeps, self._inertia, self._inertia_inv, self._p,
            self._x_spare,
        )  # fmt: skip
        rewards = y[:, K.REWARD].copy()
        if cfg.terminate_on_singularity is not None:
            terminated = y[:, K.MEASURE] < cfg.terminate_on_singularity
            rewards[terminated] -= cfg.singularity_penalty
        else:
            terminated = np.zeros(self.num_envs, dtype=bool)
        truncated = steps >= cfg.max_steps
        done = terminated | truncated
        mode = self.metadata["autoreset_mode"]

        restart = self._autoreset if mode == AutoresetMode.NEXT_STEP else None
        if restart is not None and restart.any():
            # NEXT_STEP: envs that ended last step start anew and ignore this action.
            keep = ~restart
            y = np.where(keep[:, None], y, self._y)
            obs = np.where(keep[:, None], obs, self._obs)
            steps = np.where(keep, steps, 0)
            rewards[restart] = 0.0
            terminated = terminated & keep
            truncated = truncated & keep
            done = done & keep
        # Two state buffers in turn (neither is handed out); envs restarting below get
        # their new state from _reset_envs.
        self._x_spare, self._x = self._x, x_new
        self._y, self._obs, self._steps = y, obs, steps
        infos = self._infos(y, steps, done)
        if restart is not None and restart.any():
            idx = np.flatnonzero(restart)
            self._reset_envs(idx)
            for key, val in self._infos(self._y[idx], self._steps[idx]).items():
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
        self, y: np.ndarray, steps: np.ndarray, done: np.ndarray | None = None
    ) -> dict[str, Any]:
        dt = self.config.dt
        # Views, not copies: every step's ``y`` is a fresh array that nothing writes again.
        infos: dict[str, Any] = {
            "time": steps * dt,
            "quaternion": y[:, K.Q],
            "omega": y[:, K.OMEGA],
            "gimbal_angles": y[:, K.SIGMA],
            "gimbal_rates": y[:, K.RATES],
            "cmg_momentum": y[:, K.CMG_H],
            "total_momentum_inertial": y[:, K.TOTAL_H],
            "singularity_measure": y[:, K.MEASURE],
            "attitude_error_deg": np.degrees(y[:, K.ERR_ANGLE]),
            "reward_terms": {
                name: y[:, K.REWARD_TERMS.start + j] for j, name in enumerate(K.REWARD_TERM_NAMES)
            },
        }
        if done is not None and done.any():
            cfg = self.config
            w = y[:, K.OMEGA]
            success = (np.degrees(y[:, K.ERR_ANGLE]) <= cfg.success_attitude_deg) & (
                np.sqrt(np.einsum("ij,ij->i", w, w)) <= cfg.success_rate
            )
            infos["is_success"] = success & done
            infos["_is_success"] = done.copy()
            if cfg.terminate_on_singularity is not None:
                term = np.where(
                    y[:, K.MEASURE] < cfg.terminate_on_singularity, -cfg.singularity_penalty, 0.0
                )
                infos["reward_terms"]["termination"] = term
        return infos

    def close_extras(self, **kwargs: Any) -> None:
        self._started = False

"""Load trained agents as ``Policy`` objects (SB3's ``predict``) on raw observations.

``load_policy(path, config)`` is the ``sb3`` entry of the ``cmg_gym.policy_loaders``
group, so ``cmg-gym evaluate --policy runs/ppo-s0-...`` and ``cmg-gym compare``
accept a run directory or a model zip wherever a classical policy name goes.
"""

from __future__ import annotations

import json
import pickle
import re
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3 import PPO, SAC, TD3
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.vec_env import VecNormalize

from baselines.policy import Policy
from cmg_gym.config import SlewConfig, observation_array
from training.residual import ResidualPolicy, make_base_policy

ALGOS: dict[str, type[BaseAlgorithm]] = {"ppo": PPO, "sac": SAC, "td3": TD3}
_CHECKPOINT = re.compile(r"model_(\d+)_steps\.zip")


class SB3Policy:
    """An SB3 model with its saved observation normalization, as a ``Policy``.

    ``predict`` takes raw CMGSlew-v0 observations ``(18,)`` or ``(N, 18)`` and returns
    normalized actions, deterministic unless asked otherwise.
    """

    def __init__(self, model: BaseAlgorithm, normalization: VecNormalize | None) -> None:
        self.model = model
        self.normalization = normalization

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        obs = observation_array(observation, np.float32)
        if self.normalization is not None:
            obs = self.normalization.normalize_obs(obs).astype(np.float32)
        action, state = self.model.predict(
            obs, state=state, episode_start=episode_start, deterministic=deterministic
        )
        return np.clip(action, -1.0, 1.0).astype(np.float32), state


def _resolve(path: Path) -> tuple[Path, Path | None, dict[str, Any]]:
    """(model zip, VecNormalize pickle or None, run.json contents or {}) of a run path."""
    if not path.exists():
        raise FileNotFoundError(f"policy: no such file or directory {path}")
    if path.is_dir():
        # A run directory, or its best/ (EvalCallback's best model beside its statistics).
        zip_path = next(
            (path / n for n in ("model.zip", "best_model.zip") if (path / n).is_file()), None
        )
        if zip_path is None:
            raise FileNotFoundError(f"policy: {path} has no model.zip (not a training run?)")
        run_dir = path if zip_path.name == "model.zip" else path.parent
        norm = path / "vecnormalize.pkl"
    else:
        zip_path = path
        m = _CHECKPOINT.fullmatch(path.name)
        if m is not None:
            norm = path.parent / f"model_vecnormalize_{m.group(1)}_steps.pkl"
            run_dir = path.parent.parent
        else:
            norm = path.parent / "vecnormalize.pkl"
            run_dir = path.parent if (path.parent / "run.json").is_file() else path.parent.parent
    run_json = run_dir / "run.json"
    run = json.loads(run_json.read_text()) if run_json.is_file() else {}
    return zip_path, (norm if norm.is_file() else None), run


def _algo_of(zip_path: Path, run: dict[str, Any]) -> str:
    """The algorithm of a model zip: from ``run.json``, else from the zip's policy class."""
    if run.get("algo") in ALGOS:
        return run["algo"]
    with zipfile.ZipFile(zip_path) as zf:
        data = json.loads(zf.read("data"))
    module = str(data.get("policy_class", {}).get("__module__", ""))
    for name in ("sac", "td3"):
        if f".{name}." in module:
            return name
    return "ppo"


def load_model(path: str | Path) -> tuple[BaseAlgorithm, VecNormalize | None, dict[str, Any]]:
    """The SB3 model, its VecNormalize statistics and its run.json of a run dir or zip."""
    zip_path, norm_path, run = _resolve(Path(path))
    if not zipfile.is_zipfile(zip_path):
        raise ValueError(f"policy: {zip_path} is not a zip archive (truncated or not an SB3 model)")
    try:
        algo = _algo_of(zip_path, run)
        model = ALGOS[algo].load(str(zip_path), device="cpu")
    except (KeyError, zipfile.BadZipFile, json.JSONDecodeError, EOFError) as exc:
        raise ValueError(f"policy: {zip_path} is not a readable SB3 model: {exc}") from exc
    except (ValueError, TypeError, AttributeError, RuntimeError) as exc:
        raise ValueError(
            f"policy: {zip_path} cannot be loaded as an SB3 {algo.upper()} model "
            f"(wrong algo or corrupt file): {exc}"
        ) from exc
    normalization = None
    if norm_path is not None:
        try:
            with norm_path.open("rb") as fh:
                normalization = pickle.load(fh)
        except Exception as exc:
            raise ValueError(
                f"policy: {norm_path} is not a readable VecNormalize file: {exc}"
            ) from exc
        if not isinstance(normalization, VecNormalize):
            raise ValueError(
                f"policy: {norm_path} holds a {type(normalization).__name__}, not VecNormalize"
            )
    return model, normalization, run


def load_policy(path: str, config: SlewConfig) -> Policy:
    """A trained agent (run directory or model .zip) as a deterministic ``Policy``.

    Applies the run's saved observation normalization and, for residual runs, adds
    the classical base policy (built for ``config``). Raises ``FileNotFoundError``
    for a missing path and ``ValueError`` naming the file for one that is not a
    loadable SB3 model or whose spaces do not match CMGSlew-v0's.
    """
    model, normalization, run = load_model(path)
    obs_shape = getattr(model.observation_space, "shape", None)
    act_shape = getattr(model.action_space, "shape", None)
    if obs_shape != (18,) or act_shape != (4,):
        raise ValueError(
            f"policy: {path} was trained on observation shape {obs_shape} and action shape "
            f"{act_shape}; CMGSlew-v0 has (18,) and (4,)"
        )
    if normalization is not None and normalization.obs_rms.mean.shape != (18,):
        raise ValueError(f"policy: {path} has VecNormalize statistics of the wrong shape")
    high = np.asarray(model.observation_space.high, dtype=np.float64)
    cfg_high = config.observation_bounds[1].astype(np.float64)
    if not np.allclose(high[16:], cfg_high[16:]):
        raise ValueError(
            f"policy: {path} was trained with horizon {high[16]:g} s, the config has "
            f"{cfg_high[16]:g} s (the time entries of the observation would mean other things)"
        )
    agent = SB3Policy(model, normalization)
    if run.get("residual"):
        base = make_base_policy(run["residual"], config)
        return ResidualPolicy(base, agent, float(run["residual_scale"]))
    return agent

"""Load trained agents as ``Policy`` objects (SB3's ``predict``) on raw observations.

``load_policy(path, config)`` is the ``sb3`` entry of the ``cmg_gym.policy_loaders``
group, so ``cmg-gym evaluate --policy runs/ppo-s0-...`` and ``cmg-gym compare``
accept an agent wherever a classical policy name goes.

What loads by default is data only: an agent directory in the safe format of
:mod:`training.agent_format` (a run directory of ``cmg-gym train``, its ``best/``, a
shipped agent; checked against a ``MANIFEST.json`` beside it when there is one).
SB3's own files (``model.zip``, a checkpoint zip, ``vecnormalize.pkl``) can run
arbitrary code when loaded (cloudpickle and pickle), so they load only with
``trust=True`` (``--trust``), and then with an :class:`UnsafeAgentWarning`.

An agent acts in the env it was trained in: ``load_policy`` compares the env kwargs
the agent records with those of the ``config`` it is to act in and refuses any
difference other than the scenario, unless ``allow_env_mismatch`` (``True``, or the
names of the kwargs that may differ) lets it through with an
:class:`EnvMismatchWarning` listing them. Shapes come from the agent's own spaces and
the env's, never from constants.
"""

from __future__ import annotations

import dataclasses
import io
import json
import pickle
import re
import warnings
import zipfile
from collections.abc import Collection
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.vec_env import VecNormalize

import cmg_gym  # noqa: F401  (registers the env ids)
from baselines.policy import Policy
from cmg_gym.io import read_json_object
from training.agent_format import (
    AGENT_FILE,
    ALGOS,
    AgentMetadata,
    ObsNormalization,
    read_agent,
    read_agent_env,
)
from training.memory import Memory, MemoryPolicy
from training.residual import ResidualPolicy, make_base_policy

DEFAULT_ENV_ID = "CMGSlew-v0"
"""The env id of SB3 runs that do not record one (all runs before env ids were recorded)."""
_CHECKPOINT = re.compile(r"model_(\d+)_steps\.zip")
PRETRAINED_DIR = Path(__file__).parent / "pretrained"
"""Where the shipped agents live (``python -m training.ship`` writes there)."""


def shipped_agents(root: Path = PRETRAINED_DIR) -> list[Path]:
    """Agent directories of the shipped agents (``<root>/<name>/agent.json``; one with only
    SB3's ``model.zip`` is listed too, and refused when loaded untrusted), sorted by name."""
    if not root.is_dir():
        return []
    return sorted(
        p for p in root.iterdir() if (p / "agent.json").is_file() or (p / "model.zip").is_file()
    )


class UnsafeAgentWarning(UserWarning):
    """An agent was loaded from SB3's pickle-based files (``trust=True``)."""


class EnvMismatchWarning(UserWarning):
    """An agent acts in an env other than the one it was trained in (``allow_env_mismatch``)."""


# -- the env an agent acts in ---------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class ActingEnv:
    """What an agent needs to know of an env: its validated config and its spaces."""

    env_id: str
    config: Any
    observation_space: gym.Space
    action_space: gym.Space


def cmg_env_ids() -> list[str]:
    """The registered env ids of cmg-gym."""
    return sorted(
        k
        for k, s in gym.registry.items()
        if str(s.entry_point).startswith(("cmg_gym.", "baselines."))
    )


def acting_env(env_id: str, env_kwargs: dict[str, Any]) -> ActingEnv:
    """Build ``env_id`` with ``env_kwargs`` once for its config and spaces; ``ValueError``
    for an unknown id or a bad keyword argument (naming it)."""
    if env_id not in cmg_env_ids():
        raise ValueError(f"env id: expected one of {', '.join(cmg_env_ids())}, got {env_id!r}")
    try:
        env = gym.make(env_id, disable_env_checker=True, **env_kwargs)
    except TypeError as exc:
        raise ValueError(f"env_kwargs of {env_id}: {exc}") from None
    try:
        base = env.unwrapped
        return ActingEnv(env_id, base.config, base.observation_space, base.action_space)
    finally:
        env.close()


def config_kwargs(config: Any) -> dict[str, Any]:
    """The keyword arguments that rebuild ``config`` (a cmg-gym env's config dataclass,
    whose fields are the env's keyword arguments)."""
    return {f.name: getattr(config, f.name) for f in dataclasses.fields(config)}


def _canonical(value: Any) -> Any:
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        fields = dataclasses.fields(value)
        return (
            type(value).__name__,
            tuple((f.name, _canonical(getattr(value, f.name))) for f in fields),
        )
    if isinstance(value, np.ndarray):
        return (value.shape, tuple(np.asarray(value, dtype=np.float64).ravel().tolist()))
    if isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool):
        return float(value)
    return value


def env_mismatch(trained: Any, acting: Any) -> dict[str, tuple[Any, Any]]:
    """``{kwarg: (trained value, acting value)}`` for every env keyword argument but
    ``scenario`` (meant to vary) where two configs of one env differ."""
    out = {}
    for f in dataclasses.fields(acting):
        if f.name == "scenario":
            continue
        a, b = getattr(trained, f.name), getattr(acting, f.name)
        if _canonical(a) != _canonical(b):
            out[f.name] = (a, b)
    return out


def _describe(diffs: dict[str, tuple[Any, Any]]) -> str:
    return ", ".join(f"{k} (trained {a!r}, here {b!r})" for k, (a, b) in diffs.items())


# -- the policy --------------------------------------------------------------------------------


class SB3Policy:
    """An SB3 policy network with its observation normalization, as a ``Policy``.

    ``predict`` takes raw observations of the agent's observation shape (one or a
    batch) and returns actions clipped to its action space, deterministic unless
    asked otherwise. ``metadata`` says what the agent is and where it came from;
    ``env_mismatch`` lists the env kwargs that differ from its training env.
    """

    def __init__(
        self,
        policy: BasePolicy,
        normalization: ObsNormalization | None,
        metadata: AgentMetadata,
        env_mismatch: dict[str, tuple[Any, Any]] | None = None,
    ) -> None:
        self.policy = policy
        self.normalization = normalization
        self.metadata = metadata
        self.env_mismatch = dict(env_mismatch or {})
        self._shape = tuple(metadata.observation_space.shape)
        self._low = np.asarray(metadata.action_space.low, dtype=np.float32)
        self._high = np.asarray(metadata.action_space.high, dtype=np.float32)

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        obs = np.asarray(observation, dtype=np.float32)
        n = len(self._shape)
        if obs.shape[obs.ndim - n :] != self._shape or obs.ndim not in (n, n + 1):
            raise ValueError(
                f"observation: expected shape {self._shape} or (N, *{self._shape}), got {obs.shape}"
            )
        if self.normalization is not None:
            obs = self.normalization.apply(obs).astype(np.float32)
        action, state = self.policy.predict(
            obs, state=state, episode_start=episode_start, deterministic=deterministic
        )
        return np.clip(action, self._low, self._high).astype(np.float32), state


# -- SB3's own files (trusted only) ----------------------------------------------------------


def read_run_json(path: Path) -> dict[str, Any]:
    """``run.json`` as a dict (``{}`` if absent); ``ValueError`` naming it otherwise."""
    return read_json_object(path, "policy") if path.is_file() else {}


def _sb3_files(path: Path) -> tuple[Path, Path | None, Path]:
    """(model zip, VecNormalize pickle or None, run.json path) of SB3 files at ``path``."""
    if path.is_dir():
        # A run directory, or its best/ (EvalCallback's best model beside its statistics).
        zip_path = next(
            (path / n for n in ("model.zip", "best_model.zip") if (path / n).is_file()), None
        )
        if zip_path is None:
            raise FileNotFoundError(
                f"policy: {path} has no {AGENT_FILE} or model.zip (not an agent or training run?)"
            )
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
    return zip_path, (norm if norm.is_file() else None), run_dir / "run.json"


def _zip_algo(zip_path: Path, run: dict[str, Any]) -> str:
    """Check a model zip's members and return its algorithm (run.json's, else the one its
    ``data`` names). Reads the ``data`` JSON as text only: nothing is deserialized."""
    if not zipfile.is_zipfile(zip_path):
        raise ValueError(f"policy: {zip_path} is not a zip archive (truncated or not an SB3 model)")
    try:
        with zipfile.ZipFile(zip_path) as zf:
            names = set(zf.namelist())
            for member in ("data", "policy.pth"):
                if member not in names:
                    raise ValueError(
                        f"policy: {zip_path} has no {member!r} (truncated, or not an SB3 model)"
                    )
            data = json.loads(zf.read("data"))
            for member in sorted(n for n in names if n.endswith(".pth")):
                try:  # weights_only: tensors and containers only, nothing is called
                    torch.load(io.BytesIO(zf.read(member)), map_location="cpu", weights_only=True)
                except Exception as exc:
                    raise ValueError(
                        f"policy: {zip_path}: its {member!r} is not a readable torch file: {exc}"
                    ) from None
    except (zipfile.BadZipFile, EOFError, OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"policy: {zip_path} is not a readable zip archive: {exc}") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"policy: {zip_path}: its 'data' is not valid JSON: {exc}") from None
    if not isinstance(data, dict):
        raise ValueError(f"policy: {zip_path}: its 'data' must be a JSON object")
    if run.get("algo") in ALGOS:
        return run["algo"]
    policy_class = data.get("policy_class")
    module = str(policy_class.get("__module__", "")) if isinstance(policy_class, dict) else ""
    for name in ("sac", "td3"):
        if f".{name}." in module:
            return name
    return "ppo"


def _untrusted(path: Path, zip_path: Path, norm: Path | None) -> ValueError:
    files = f"{zip_path}" + (f" and {norm}" if norm is not None else "")
    safe = zip_path.parent / AGENT_FILE
    hint = (
        f"load {zip_path.parent} instead (its {AGENT_FILE} is the same agent as data)"
        if safe.is_file()
        else "convert a run you trust to the safe format with "
        f"`python -m training.ship convert {zip_path.parent}`"
    )
    return ValueError(
        f"policy: {path} is SB3's own format ({files}), which can run arbitrary code when "
        f"loaded (cloudpickle/pickle); refusing to load it. Either {hint}, or pass "
        "trust=True (--trust) for files you made yourself."
    )


def load_model(
    path: str | Path, trust: bool = False
) -> tuple[BaseAlgorithm, VecNormalize | None, dict[str, Any]]:
    """SB3's own files of a run dir or zip: the model, its VecNormalize and its run.json.

    These can run code when loaded, so ``trust=True`` is required (it warns with
    :class:`UnsafeAgentWarning`); without it, a ``ValueError``. Every unreadable file
    is a ``ValueError`` naming it.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"policy: no such file or directory {path}")
    zip_path, norm_path, run_json = _sb3_files(path)
    if not trust:
        raise _untrusted(path, zip_path, norm_path)
    run = read_run_json(run_json)
    algo = _zip_algo(zip_path, run)
    warnings.warn(
        UnsafeAgentWarning(
            f"policy: loading SB3 files {zip_path}"
            + (f" and {norm_path}" if norm_path is not None else "")
            + " with trust=True: they can run arbitrary code; load only files you made yourself"
        ),
        stacklevel=3,
    )
    try:
        model = ALGOS[algo].load(str(zip_path), device="cpu")
    except Exception as exc:  # SB3 raises anything from AssertionError to UnboundLocalError
        raise ValueError(
            f"policy: {zip_path} cannot be loaded as an SB3 {algo.upper()} model "
            f"(wrong algo or corrupt file): {type(exc).__name__}: {exc}"
        ) from None
    normalization = None
    if norm_path is not None:
        try:
            with norm_path.open("rb") as fh:
                normalization = pickle.load(fh)
        except Exception as exc:
            raise ValueError(
                f"policy: {norm_path} is not a readable VecNormalize file: {exc}"
            ) from None
        if not isinstance(normalization, VecNormalize):
            raise ValueError(
                f"policy: {norm_path} holds a {type(normalization).__name__}, not VecNormalize"
            )
        shape = tuple(getattr(normalization.obs_rms, "mean", np.zeros(0)).shape)
        if shape != tuple(model.observation_space.shape):
            raise ValueError(
                f"policy: {norm_path} has statistics of shape {shape}, the model's "
                f"observations have shape {model.observation_space.shape}"
            )
    return model, normalization, run


def _sb3_agent(
    path: Path, trust: bool
) -> tuple[AgentMetadata, BasePolicy, ObsNormalization | None]:
    model, vn, run = load_model(path, trust=trust)
    env_kwargs = run.get("env_kwargs")
    residual = run.get("residual")
    meta = AgentMetadata(
        algo=next(k for k, c in ALGOS.items() if isinstance(model, c)),
        env_id=str(run.get("env_id", DEFAULT_ENV_ID)),
        env_kwargs=dict(env_kwargs) if isinstance(env_kwargs, dict) else None,
        observation_space=model.observation_space,
        action_space=model.action_space,
        num_timesteps=int(model.num_timesteps),
        residual=residual if isinstance(residual, str) else None,
        residual_scale=float(run["residual_scale"]) if isinstance(residual, str) else None,
        source=str(path),
        trusted=True,
    )
    return meta, model.policy, ObsNormalization.from_vec_normalize(vn)


# -- loading -------------------------------------------------------------------------------------


def load_agent(
    path: str | Path, trust: bool = False
) -> tuple[AgentMetadata, BasePolicy, ObsNormalization | None]:
    """An agent's metadata, SB3 policy network and observation normalization.

    ``path``: an agent directory (``agent.json``), that file itself, or, with
    ``trust=True`` only, SB3's own files (a run directory without ``agent.json``, a
    model or checkpoint zip). ``FileNotFoundError`` for a missing path, ``ValueError``
    naming the file for anything unreadable or untrusted.
    """
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"policy: no such file or directory {p}")
    if p.is_dir() and (p / AGENT_FILE).is_file():
        return read_agent(p)
    if p.is_file() and p.name == AGENT_FILE:
        return read_agent(p.parent)
    if p.is_file() and p.suffix != ".zip":
        raise ValueError(
            f"policy: {p} is neither an agent directory, its {AGENT_FILE}, nor a model zip"
        )
    return _sb3_agent(p, trust)


def trained_env(path: str | Path) -> tuple[str, dict[str, Any]] | None:
    """``(env_id, env_kwargs)`` an agent at ``path`` was trained with, read from its JSON
    metadata only (``agent.json``, else the run's ``run.json``); ``None`` if it records
    none. Lets ``cmg-gym evaluate`` evaluate an agent in its own env by default."""
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"policy: no such file or directory {p}")
    if p.is_dir() and (p / AGENT_FILE).is_file():
        return read_agent_env(p)
    if p.is_file() and p.name == AGENT_FILE:
        return read_agent_env(p.parent)
    _, _, run_json = _sb3_files(p)
    run = read_run_json(run_json)
    if not isinstance(run.get("env_kwargs"), dict):
        return None
    return str(run.get("env_id", DEFAULT_ENV_ID)), dict(run["env_kwargs"])


def load_policy(
    path: str | Path,
    config: Any = None,
    *,
    env_id: str | None = None,
    trust: bool = False,
    allow_env_mismatch: bool | Collection[str] = False,
) -> Policy:
    """A trained agent as a deterministic ``Policy`` acting in ``config``'s env.

    ``path``: see :func:`load_agent` (``trust`` admits SB3's pickle-based files).
    ``config``: the env config to act in (e.g. a :class:`cmg_gym.config.SlewConfig`);
    default: the agent's own training env. ``env_id``: the env id to act in (default
    the agent's). The agent is refused (``ValueError``) when its observation or action
    shape differs from the env's, and when its env id or env kwargs (any but
    ``scenario``) differ, unless ``allow_env_mismatch`` is ``True`` or names every
    differing kwarg; then it loads with an :class:`EnvMismatchWarning` listing them.
    Applies the saved observation normalization and, for residual agents, adds the
    classical base policy built for ``config``.
    """
    meta, network, normalization = load_agent(path, trust=trust)
    acting_id = env_id or meta.env_id
    trained = acting_env(meta.env_id, meta.env_kwargs) if meta.env_kwargs is not None else None
    if config is None:
        if trained is None:
            raise ValueError(
                f"policy: {path} records no env kwargs (an SB3 zip without run.json); "
                "give the config of the env to evaluate it in"
            )
        env = trained if acting_id == meta.env_id else acting_env(acting_id, meta.env_kwargs)
    else:
        env = acting_env(acting_id, config_kwargs(config))
    # an agent with memory reads its memory's input, several observations in one
    seen = Memory(meta.memory).space(env.observation_space) if meta.memory else env.observation_space
    for what, mine, theirs in (
        ("observation", meta.observation_space.shape, seen.shape),
        ("action", meta.action_space.shape, env.action_space.shape),
    ):
        if tuple(mine) != tuple(theirs):
            raise ValueError(
                f"policy: {path} was trained on {what} shape {tuple(mine)}; {acting_id} with "
                f"these kwargs has {tuple(theirs)}"
            )
    diffs: dict[str, tuple[Any, Any]] = {}
    if acting_id != meta.env_id:
        diffs["env_id"] = (meta.env_id, acting_id)
    elif trained is not None:
        diffs.update(env_mismatch(trained.config, env.config))
    else:
        # No recorded kwargs (a bare zip): the observation bounds hold the horizon and rate bound.
        space = seen
        if not (
            np.array_equal(meta.observation_space.low, space.low)
            and np.array_equal(meta.observation_space.high, space.high)
        ):
            diffs["observation bounds"] = (
                meta.observation_space.high.tolist(),
                space.high.tolist(),
            )
    if diffs:
        allowed = allow_env_mismatch is True or (
            not isinstance(allow_env_mismatch, bool) and set(diffs) <= set(allow_env_mismatch)
        )
        if not allowed:
            raise ValueError(
                f"policy: {path} was trained in another env than the one it would act in: "
                f"{_describe(diffs)}. Evaluate it with its own env kwargs, or pass "
                "allow_env_mismatch=True (--allow-env-mismatch) to act there anyway"
            )
        warnings.warn(
            EnvMismatchWarning(
                f"policy: {path} acts in another env than it was trained in: {_describe(diffs)}"
            ),
            stacklevel=2,
        )
    agent: Policy = SB3Policy(network, normalization, meta, diffs)
    if meta.memory is not None:
        agent = MemoryPolicy(agent, meta.memory)
    if meta.residual is None:
        return agent
    return ResidualPolicy(
        make_base_policy(meta.residual, env.config), agent, float(meta.residual_scale)
    )


# The metadata reader travels with the loader, so that ``cmg-gym evaluate`` finds it
# through the ``cmg_gym.policy_loaders`` entry point alone.
load_policy.trained_env = trained_env  # type: ignore[attr-defined]

"""Load trained agents as ``Policy`` objects (SB3's ``predict``) on raw observations.

``load_policy(path, config)`` is the ``sb3`` entry of the ``cmg_gym.policy_loaders``
group, so ``cmg-gym evaluate --policy runs/ppo-s0-...`` and ``cmg-gym compare``
accept an agent wherever a classical policy name goes. Every agent acts through the
torch-free compiled forward pass of :mod:`training.agents.inference`; torch and SB3 are
imported only to read SB3's own files (``trust=True``) and by :func:`load_agent`, which
returns the SB3 policy itself.

What loads by default is data only: an agent directory in the safe format of
:mod:`training.agents.format` (a run directory of ``cmg-gym train``, its ``best/``, a
shipped agent; checked against a ``MANIFEST.json`` beside it when there is one).
SB3's own files (a model or checkpoint zip, ``vecnormalize.pkl``: of a ``cmg-gym
train`` run, an RL Baselines3 Zoo run or a plain ``model.save()``, see
:mod:`training.agents.sb3_files`) can run arbitrary code when loaded (cloudpickle and
pickle), so they load only with ``trust=True`` (``--trust``), and then with an
:class:`UnsafeAgentWarning`. Their env id and env kwargs come from what the run
recorded (``run.json``, the Zoo's ``args.yml`` and ``config.yml``); where nothing
records them, the env to act in must be given, and is never assumed.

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
import sys
import warnings
import zipfile
from collections.abc import Collection
from pathlib import Path
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np

import cmg_gym  # noqa: F401  (registers the env ids)
from baselines.policy import Policy
from training.agents.action_map import parse_action_map
from training.agents.format import (
    AGENT_FILE,
    POLICY_CLASS_NAMES,
    AgentMetadata,
    ObsNormalization,
    policy_kwargs_json,
    read_agent,
    read_agent_env,
    read_agent_files,
)
from training.agents.inference import agent_policy
from training.agents.memory import Memory, MemoryPolicy
from training.agents.residual import ResidualPolicy, make_base_policy
from training.agents.sb3_files import SB3Files, TrainingRecord, find_sb3_files

if TYPE_CHECKING:
    from stable_baselines3.common.base_class import BaseAlgorithm
    from stable_baselines3.common.policies import BasePolicy
    from stable_baselines3.common.vec_env import VecNormalize

PRETRAINED_DIR = Path(__file__).parent.parent / "pretrained"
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


# -- SB3's own files (trusted only) ----------------------------------------------------------


def _zip_algo(zip_path: Path, declared: tuple[str, Path] | None) -> str:
    """Check a model zip's members and return its algorithm (the one the run's files
    name, ``declared``, checked against the zip's policy class). Reads the ``data`` JSON
    as text and the ``.pth`` members with torch's ``weights_only`` loader: nothing is
    deserialized into objects."""
    import torch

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
                        f"policy: {zip_path}: its {member!r} is not a readable torch file: "
                        f"{_first_line(exc)}"
                    ) from None
    except (zipfile.BadZipFile, EOFError, OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"policy: {zip_path} is not a readable zip archive: {exc}") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"policy: {zip_path}: its 'data' is not valid JSON: {exc}") from None
    if not isinstance(data, dict):
        raise ValueError(f"policy: {zip_path}: its 'data' must be a JSON object")
    policy_class = data.get("policy_class")
    module = str(policy_class.get("__module__", "")) if isinstance(policy_class, dict) else ""
    # PPO's policy class is SB3's common ActorCriticPolicy; SAC's and TD3's name their algo.
    found = next((name for name in ("sac", "td3") if f".{name}." in module), "ppo")
    if declared is None:
        return found
    algo, source = declared
    if algo not in POLICY_CLASS_NAMES:
        raise ValueError(
            f"policy: {source} says the algo is {algo!r}; agents can be "
            f"{', '.join(POLICY_CLASS_NAMES)}"
        )
    if algo != found:
        raise ValueError(
            f"policy: {source} says {algo.upper()}, but {zip_path} holds a {found.upper()} "
            f"policy ({module or 'no policy class'})"
        )
    return algo


def _warn_caller(warning: Warning) -> None:
    """Warn at the first caller outside this module (the loaders reach :func:`load_model`
    through one to three of its functions)."""
    frame, level = sys._getframe(1), 2
    while frame is not None and frame.f_globals.get("__name__") == __name__:
        frame, level = frame.f_back, level + 1
    warnings.warn(warning, stacklevel=level)


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def _untrusted(path: Path, files: SB3Files) -> ValueError:
    listed = f"{files.model}" + (f" and {files.vecnormalize}" if files.vecnormalize else "")
    safe = files.model.parent / AGENT_FILE
    if safe.is_file():
        hint = f"load {files.model.parent} instead (its {AGENT_FILE} is the same agent as data)"
    else:
        env = "" if files.record is not None else " --env-id ID --env-kwarg KEY=VALUE"
        hint = (
            "convert files you trust to the safe format with "
            f"`cmg-gym export {path} --trust --out DIR{env}`"
        )
    return ValueError(
        f"policy: {path} is SB3's own format ({listed}), which can run arbitrary code when "
        f"loaded (cloudpickle/pickle); refusing to load it. Either {hint}, or pass "
        "trust=True (--trust) for files you made yourself."
    )


def load_model(
    path: str | Path, trust: bool = False
) -> tuple[BaseAlgorithm, VecNormalize | None, TrainingRecord | None]:
    """SB3's own files at ``path`` (see :func:`training.agents.sb3_files.find_sb3_files`): the
    model, its VecNormalize and what the run records of its env (``None`` if nothing).

    These can run code when loaded, so ``trust=True`` is required (it warns with
    :class:`UnsafeAgentWarning`); without it, a ``ValueError``. Every unreadable file
    is a ``ValueError`` naming it.
    """
    path = Path(path)
    files = find_sb3_files(path)
    if not trust:
        raise _untrusted(path, files)
    _warn_caller(
        UnsafeAgentWarning(
            f"policy: loading SB3 files {files.model}"
            + (f" and {files.vecnormalize}" if files.vecnormalize is not None else "")
            + " with trust=True: they can run arbitrary code; load only files you made yourself"
        )
    )
    algo = _zip_algo(files.model, files.algo)
    from stable_baselines3.common.vec_env import VecNormalize

    from training.agents.format import ALGOS

    try:
        model = ALGOS[algo].load(str(files.model), device="cpu")
    except Exception as exc:  # SB3 raises anything from AssertionError to UnboundLocalError
        raise ValueError(
            f"policy: {files.model} cannot be loaded as an SB3 {algo.upper()} model "
            f"(wrong algo or corrupt file): {type(exc).__name__}: {_first_line(exc)}"
        ) from None
    normalization = None
    if files.vecnormalize is not None:
        norm_path = files.vecnormalize
        try:
            with norm_path.open("rb") as fh:
                normalization = pickle.load(fh)
        except Exception as exc:
            raise ValueError(
                f"policy: {norm_path} is not a readable VecNormalize file: {_first_line(exc)}"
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
    return model, normalization, files.record


def _sb3_agent(
    path: Path, trust: bool
) -> tuple[AgentMetadata, BasePolicy, ObsNormalization | None]:
    model, vn, record = load_model(path, trust=trust)
    from training.agents.format import ALGOS

    policy = model.policy
    meta = AgentMetadata(
        algo=next(k for k, c in ALGOS.items() if isinstance(model, c)),
        env_id=record.env_id if record is not None else None,
        env_kwargs=dict(record.env_kwargs) if record is not None else None,
        observation_space=model.observation_space,
        action_space=model.action_space,
        num_timesteps=int(model.num_timesteps),
        residual=record.residual if record is not None else None,
        residual_scale=record.residual_scale if record is not None else None,
        residual_projection=(record.residual_projection if record is not None else None) or "none",
        source=str(path),
        trusted=True,
        policy_kwargs=policy_kwargs_json(policy),
        action_map=parse_action_map(record.action_map if record is not None else None, str(path)),
    )
    return meta, policy, ObsNormalization.from_vec_normalize(vn)


def shipped_names(root: Path = PRETRAINED_DIR) -> list[str]:
    """Names of the shipped agents (``load_policy("ppo_v1_s2")``), sorted."""
    return [p.name for p in shipped_agents(root)]


def agent_path(spec: str | Path, root: Path = PRETRAINED_DIR) -> Path:
    """The agent ``spec`` names: a path that exists, else a shipped agent's name.

    A path wins over a name, so a run directory called like a shipped agent is the run.
    ``FileNotFoundError`` for neither, listing the shipped names.
    """
    p = Path(spec)
    if p.exists():
        return p
    if p.name == str(spec) and (root / p.name).is_dir():
        return root / p.name
    names = ", ".join(shipped_names(root)) or "none installed"
    raise FileNotFoundError(
        f"policy: {spec} is neither a file or directory nor a shipped agent (shipped: {names})"
    )


# -- loading -------------------------------------------------------------------------------------


def _safe_dir(p: Path) -> Path | None:
    """The agent directory ``p`` names (it or its ``agent.json``), or ``None``."""
    if p.is_dir() and (p / AGENT_FILE).is_file():
        return p
    if p.is_file() and p.name == AGENT_FILE:
        return p.parent
    if p.is_file() and p.suffix != ".zip":
        raise ValueError(
            f"policy: {p} is neither an agent directory, its {AGENT_FILE}, nor a model zip"
        )
    return None


def load_agent(
    path: str | Path, trust: bool = False
) -> tuple[AgentMetadata, BasePolicy, ObsNormalization | None]:
    """An agent's metadata, SB3 policy network (torch) and observation normalization.

    ``path``: a shipped agent's name (:func:`shipped_names`), an agent directory
    (``agent.json``), that file itself, or, with
    ``trust=True`` only, SB3's own files (a run directory without ``agent.json``, an RL
    Zoo run directory, a model or checkpoint zip). ``FileNotFoundError`` for a missing
    path, ``ValueError`` naming the file for anything unreadable or untrusted.
    """
    p = agent_path(path)
    safe = _safe_dir(p)
    if safe is not None:
        return read_agent(safe)
    return _sb3_agent(p, trust)


def load_agent_files(
    path: str | Path, trust: bool = False
) -> tuple[AgentMetadata, dict[str, np.ndarray], ObsNormalization | None]:
    """Like :func:`load_agent`, with the weights as numpy arrays (the SB3 ``state_dict``
    by name): needs neither torch nor SB3 for an agent directory."""
    p = agent_path(path)
    safe = _safe_dir(p)
    if safe is not None:
        return read_agent_files(safe)
    meta, policy, normalization = _sb3_agent(p, trust)
    state = {k: v.detach().cpu().numpy() for k, v in policy.state_dict().items()}
    return meta, state, normalization


def trained_env(path: str | Path) -> tuple[str, dict[str, Any]] | None:
    """``(env_id, env_kwargs)`` an agent at ``path`` was trained with, read from its JSON
    or YAML records only (``agent.json``, else the run's ``run.json`` or the RL Zoo's
    ``args.yml`` and ``config.yml``); ``None`` if nothing records them. Lets
    ``cmg-gym evaluate`` evaluate an agent in its own env by default."""
    p = agent_path(path)
    safe = _safe_dir(p)
    if safe is not None:
        env_id, env_kwargs = read_agent_env(safe)
        source: Path = safe / AGENT_FILE
    else:
        record = find_sb3_files(p).record
        if record is None:
            return None
        env_id, env_kwargs, source = record.env_id, dict(record.env_kwargs), record.source
    if env_id not in cmg_env_ids():
        raise ValueError(
            f"policy: {source} records env id {env_id!r}, not a cmg-gym env "
            f"({', '.join(cmg_env_ids())})"
        )
    return env_id, env_kwargs


def _weights_file(meta: AgentMetadata) -> str:
    src = Path(meta.source)
    return str(src if meta.trusted else src / "policy.safetensors")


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
    the agent's; required for SB3 files that record none). The agent is refused
    (``ValueError``) when its observation or action shape differs from the env's, and
    when its env id or env kwargs (any but ``scenario``) differ, unless
    ``allow_env_mismatch`` is ``True`` or names every differing kwarg; then it loads with
    an :class:`EnvMismatchWarning` listing them. The policy is an
    :class:`~training.agents.inference.AgentPolicy` (normalization and action squashing
    included) and, for residual agents, a :class:`ResidualPolicy` adding the classical
    base policy built for ``config``.
    """
    meta, state, normalization = load_agent_files(path, trust=trust)
    acting_id = env_id or meta.env_id
    if acting_id is None:
        raise ValueError(
            f"policy: {path} records no env id (no run.json or RL Zoo args.yml beside it); "
            "give the env it was trained in: env_id and its config (--env-id, --env-kwarg)"
        )
    try:
        trained = acting_env(meta.env_id, meta.env_kwargs) if meta.env_kwargs is not None else None
    except ValueError as exc:
        raise ValueError(
            f"policy: {path} was trained in an env this cmg-gym has not: {exc}"
        ) from None
    if config is None:
        if trained is None:
            raise ValueError(
                f"policy: {path} records no env kwargs (an SB3 zip nothing records); "
                "give the config of the env to evaluate it in"
            )
        env = trained if acting_id == meta.env_id else acting_env(acting_id, meta.env_kwargs)
    else:
        env = acting_env(acting_id, config_kwargs(config))
    # an agent with memory reads its memory's input, several observations in one
    seen = (
        Memory(meta.memory).space(env.observation_space) if meta.memory else env.observation_space
    )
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
    if meta.env_id is not None and acting_id != meta.env_id:
        diffs["env_id"] = (meta.env_id, acting_id)
    elif trained is not None:
        diffs.update(env_mismatch(trained.config, env.config))
    else:
        # Nothing recorded (a plain zip): the observation bounds hold the horizon and rate bound.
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
    agent: Policy = agent_policy(
        meta, state, normalization, f"policy: {_weights_file(meta)}", diffs
    )
    if meta.memory is not None:
        agent = MemoryPolicy(agent, meta.memory)
    if meta.residual is None:
        return agent
    return ResidualPolicy(
        make_base_policy(meta.residual, env.config), agent, float(meta.residual_scale),
        projection=meta.residual_projection, cluster=env.config.cluster,
    )  # fmt: skip


# The metadata reader travels with the loader, so that ``cmg-gym evaluate`` finds it
# through the ``cmg_gym.policy_loaders`` entry point alone.
load_policy.trained_env = trained_env  # type: ignore[attr-defined]

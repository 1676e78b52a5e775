"""The safe agent format: a trained agent as data only, so that loading it runs no code.

SB3's own files are not data: ``model.zip`` stores its spaces, schedules and policy
arguments as cloudpickle (``:serialized:`` entries of its ``data`` JSON, unpickled by
``PPO.load``), and ``vecnormalize.pkl`` is a pickle. Unpickling a file runs whatever
code it names. An agent directory in this format holds instead:

==========================  ================================================================
``agent.json``              ``format`` (``"cmg-gym-agent"``), ``format_version``, ``algo``,
                            ``env_id``, ``env_kwargs`` (as trained), ``policy_class`` (the SB3
                            class, from an allowlist per algo) and ``policy_kwargs`` (its
                            constructor arguments: ``net_arch``, ``activation_fn`` by name,
                            ...), ``observation_space`` and ``action_space`` (Box: shape,
                            dtype, low, high), ``num_timesteps``, ``residual`` (base policy
                            name or null), ``residual_scale``, ``residual_projection``
                            (``"null"``: the correction is torque-free gimbal motion;
                            absent means ``"none"``) and ``memory`` (null, or a kind
                            of :mod:`training.agents.memory`: ``"first_observation"``, the
                            network reads ``[obs, first obs of the episode]``; ``"history"``,
                            the last observations; absent means null) and
                            ``action_map`` (how the agent's output in [-1, 1] becomes the
                            env's action, ``{"kind", "scale"}``, :mod:`training.agents.action_map`;
                            absent means the identity)
``policy.safetensors``      the SB3 policy's ``state_dict`` (actor and critics), safetensors
``normalization.json``      the observation normalization of ``VecNormalize``: ``mean`` and
                            ``var`` (float64 lists), ``clip_obs``, ``epsilon``, ``count``;
                            absent when the run did not normalize observations
==========================  ================================================================

Reading needs neither torch nor SB3: :func:`read_agent_files` parses ``agent.json``
(no class or function is named by the file except through the allowlists below), loads
the weights as numpy arrays with ``safetensors.numpy`` and returns the normalization as
numbers; :class:`ObsNormalization` applies it as ``VecNormalize.normalize_obs`` does, and
:mod:`training.agents.inference` runs the actor on them. :func:`read_agent` rebuilds the SB3
policy itself (torch, for training and for checks against SB3). ``cmg-gym train`` writes
this format for the final agent and ``best/``; :func:`export_agent` writes it from any SB3
policy, :func:`write_agent_files` from plain arrays (an SBX agent, :mod:`training.agents.sbx`).

torch and SB3 are imported only where their classes are needed: building or writing an
SB3 policy, and the class tables :data:`ALGOS`, :data:`POLICY_CLASSES` and
:data:`ACTIVATIONS`, which this module resolves on first use.

A directory of agents may hold a ``MANIFEST.json`` beside them (``training/pretrained/``
does): the SHA-256 of every file of every agent, checked by :func:`read_agent_files`
before anything is parsed (:func:`write_manifest`, :func:`verify_manifest`).
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from gymnasium import spaces
from safetensors.numpy import load as load_safetensors
from safetensors.numpy import save as save_safetensors

from cmg_gym.io import atomic_write, jsonable, write_json
from training.agents.action_map import IDENTITY, ActionMap, action_map_json, parse_action_map
from training.agents.memory import check_memory
from training.agents.residual import check_projection

if TYPE_CHECKING:
    import torch
    from stable_baselines3.common.base_class import BaseAlgorithm
    from stable_baselines3.common.policies import BasePolicy
    from stable_baselines3.common.vec_env import VecNormalize

FORMAT = "cmg-gym-agent"
FORMAT_VERSION = 3
"""The newest version this cmg-gym writes and reads. Version 2 adds ``action_map``,
version 3 ``residual_projection``; an agent is written with the oldest version that holds
it (the identity map and no projection: version 1, the same bytes as before), so that
older readers keep loading what they can act on and refuse the rest with their one-line
error instead of ignoring a key and acting wrongly."""
FORMAT_VERSIONS = (1, 2, 3)
"""The versions :func:`read_agent_files` reads."""
AGENT_FILE = "agent.json"
WEIGHTS_FILE = "policy.safetensors"
NORMALIZATION_FILE = "normalization.json"
MANIFEST_FILE = "MANIFEST.json"
MANIFEST_FORMAT = "cmg-gym-manifest"

POLICY_CLASS_NAMES: dict[str, str] = {
    "ppo": "ActorCriticPolicy",
    "sac": "SACPolicy",
    "td3": "TD3Policy",
}
"""The one SB3 policy class each algorithm's ``MlpPolicy`` is, by name; the only classes
an agent may be."""
ACTIVATION_NAMES = ("ReLU", "Tanh", "ELU", "LeakyReLU", "GELU", "SiLU", "Sigmoid", "Identity")
"""The activation functions an agent may use, by their ``torch.nn`` names."""
CLASS_ARGUMENT_NAMES: dict[str, tuple[str, ...]] = {
    "activation_fn": ACTIVATION_NAMES,
    "optimizer_class": ("Adam", "AdamW", "RMSprop", "SGD"),
    "features_extractor_class": ("FlattenExtractor",),
}
"""Constructor arguments that are classes, and the names agent.json may give them."""

_NOT_STORED = ("observation_space", "action_space", "lr_schedule")


@functools.cache
def _sb3_classes() -> dict[str, Any]:
    """The class tables, from torch and SB3 (imported here, on first use)."""
    import torch
    from stable_baselines3 import PPO, SAC, TD3
    from stable_baselines3.common.policies import ActorCriticPolicy
    from stable_baselines3.common.torch_layers import FlattenExtractor
    from stable_baselines3.sac.policies import SACPolicy
    from stable_baselines3.td3.policies import TD3Policy

    activations = {name: getattr(torch.nn, name) for name in ACTIVATION_NAMES}
    return {
        "ALGOS": {"ppo": PPO, "sac": SAC, "td3": TD3},
        "POLICY_CLASSES": {"ppo": ActorCriticPolicy, "sac": SACPolicy, "td3": TD3Policy},
        "ACTIVATIONS": activations,
        "class_arguments": {
            "activation_fn": activations,
            "optimizer_class": {
                n: getattr(torch.optim, n) for n in CLASS_ARGUMENT_NAMES["optimizer_class"]
            },
            "features_extractor_class": {"FlattenExtractor": FlattenExtractor},
        },
    }


def __getattr__(name: str) -> Any:
    """``ALGOS`` (``{"ppo": PPO, ...}``), ``POLICY_CLASSES`` (the SB3 policy class per algo)
    and ``ACTIVATIONS`` (``{"ReLU": torch.nn.ReLU, ...}``): resolved on first use, so
    that importing this module needs neither torch nor SB3."""
    if name in ("ALGOS", "POLICY_CLASSES", "ACTIVATIONS"):
        return _sb3_classes()[name]
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


@dataclass(frozen=True)
class ObsNormalization:
    """Observation statistics of ``VecNormalize``, applied without it:
    ``clip((obs - mean) / sqrt(var + epsilon), -clip_obs, clip_obs)``."""

    mean: np.ndarray
    var: np.ndarray
    clip_obs: float
    epsilon: float
    count: float

    def apply(self, obs: np.ndarray) -> np.ndarray:
        """Normalized ``obs`` (float64, as ``VecNormalize.normalize_obs`` computes it)."""
        return np.clip(
            (obs - self.mean) / np.sqrt(self.var + self.epsilon), -self.clip_obs, self.clip_obs
        )

    @classmethod
    def from_vec_normalize(cls, vn: VecNormalize | None) -> ObsNormalization | None:
        """The observation part of a ``VecNormalize`` (``None`` if it does not normalize them)."""
        if vn is None or not vn.norm_obs:
            return None
        return cls(
            mean=np.array(vn.obs_rms.mean, dtype=np.float64),
            var=np.array(vn.obs_rms.var, dtype=np.float64),
            clip_obs=float(vn.clip_obs),
            epsilon=float(vn.epsilon),
            count=float(vn.obs_rms.count),
        )

    def to_json(self) -> dict[str, Any]:
        """The contents of ``normalization.json``."""
        return {
            "mean": self.mean.tolist(),
            "var": self.var.tolist(),
            "clip_obs": self.clip_obs,
            "epsilon": self.epsilon,
            "count": self.count,
        }

    @classmethod
    def from_json(cls, data: Any, path: Path, shape: tuple[int, ...]) -> ObsNormalization:
        """Parse ``normalization.json`` for observations of ``shape``; ``ValueError`` naming
        ``path`` and the entry otherwise."""
        if not isinstance(data, dict):
            raise ValueError(f"policy: {path} must hold a JSON object, got {type(data).__name__}")
        arrays = {}
        for key in ("mean", "var"):
            try:
                arr = np.asarray(data[key], dtype=np.float64)
            except KeyError:
                raise ValueError(f"policy: {path} has no {key!r}") from None
            except (TypeError, ValueError):
                raise ValueError(f"policy: {path}: {key!r} must be a list of numbers") from None
            if arr.shape != shape:
                raise ValueError(
                    f"policy: {path}: {key!r} has shape {arr.shape}, the agent's observations "
                    f"have shape {shape}"
                )
            if not np.all(np.isfinite(arr)) or (key == "var" and np.any(arr < 0)):
                raise ValueError(f"policy: {path}: {key!r} must be finite (var >= 0)")
            arrays[key] = arr
        scalars = {}
        for key in ("clip_obs", "epsilon", "count"):
            value = data.get(key)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ValueError(f"policy: {path}: {key!r} must be a number, got {value!r}")
            if not math.isfinite(value) or value < 0:
                raise ValueError(f"policy: {path}: {key!r} must be finite and >= 0, got {value!r}")
            scalars[key] = float(value)
        return cls(mean=arrays["mean"], var=arrays["var"], **scalars)


@dataclass(frozen=True)
class AgentMetadata:
    """What an agent is, apart from its weights: the contents of ``agent.json``."""

    algo: str
    env_id: str | None
    """The env id it was trained in (``None`` if unknown: an SB3 zip nothing records)."""
    env_kwargs: dict[str, Any] | None
    """The env kwargs it was trained with (``None`` if unknown: an SB3 zip nothing records)."""
    observation_space: spaces.Box
    action_space: spaces.Box
    num_timesteps: int
    residual: str | None = None
    residual_scale: float | None = None
    memory: str | None = None
    """What the agent remembers (:data:`training.agents.memory.MEMORY_KINDS`), or ``None``."""
    source: str = ""
    """The file or directory it was read from."""
    trusted: bool = False
    """Read from SB3's pickle-based files (with ``trust=True``), not from this format."""
    policy_kwargs: dict[str, Any] = dataclasses.field(default_factory=dict)
    """The policy's constructor arguments as ``agent.json`` holds them (classes by name)."""
    action_map: ActionMap = IDENTITY
    """``a_env = f(a_agent)``, applied after the actor's squashing or clipping
    (:mod:`training.agents.action_map`); the identity for agents that record none."""
    residual_projection: str = "none"
    """A residual agent's correction projection (:data:`training.agents.residual.PROJECTIONS`)."""


# -- writing -----------------------------------------------------------------------------


def _box_to_json(space: spaces.Space, name: str) -> dict[str, Any]:
    if not isinstance(space, spaces.Box):
        raise ValueError(f"{name}: only Box spaces can be exported, got {space}")

    def bound(a: np.ndarray) -> list[Any]:
        return [float(v) if math.isfinite(v) else ("inf" if v > 0 else "-inf") for v in a.ravel()]

    return {
        "type": "Box",
        "shape": list(space.shape),
        "dtype": str(space.dtype),
        "low": bound(space.low),
        "high": bound(space.high),
    }


def policy_kwargs_json(policy: BasePolicy) -> dict[str, Any]:
    """An SB3 policy's constructor arguments as ``agent.json`` stores them (classes by
    name); ``ValueError`` for a class outside the allowlists or an argument that is not
    plain data."""
    params = dict(policy._get_constructor_parameters())
    for key in _NOT_STORED:
        params.pop(key, None)
    if hasattr(policy, "share_features_extractor"):
        # Not among SB3's constructor parameters for SAC and TD3, but it shapes the modules.
        params["share_features_extractor"] = bool(policy.share_features_extractor)
    class_arguments = _sb3_classes()["class_arguments"]
    out: dict[str, Any] = {}
    for key, value in params.items():
        if key in class_arguments:
            names = [n for n, c in class_arguments[key].items() if c is value]
            if not names:
                raise ValueError(
                    f"export: {key}={value!r} is not one of {sorted(class_arguments[key])}"
                )
            out[key] = names[0]
            continue
        plain = jsonable(value)
        if not _is_plain(plain):
            raise ValueError(f"export: policy argument {key}={value!r} is not plain JSON data")
        out[key] = plain
    return out


def _is_plain(value: Any) -> bool:
    if isinstance(value, dict):
        return all(isinstance(k, str) and _is_plain(v) for k, v in value.items())
    if isinstance(value, list):
        return all(_is_plain(v) for v in value)
    return isinstance(value, (str, int, float, bool, type(None)))


def agent_json(
    algo: str,
    *,
    env_id: str,
    env_kwargs: dict[str, Any],
    policy_kwargs: dict[str, Any],
    observation_space: spaces.Space,
    action_space: spaces.Space,
    num_timesteps: int,
    residual: str | None = None,
    residual_scale: float | None = None,
    memory: str | None = None,
    action_map: ActionMap | dict[str, Any] | None = None,
    residual_projection: str | None = None,
) -> dict[str, Any]:
    """The contents of ``agent.json``; ``ValueError`` for an unknown algo, arguments that
    are not plain data or name a class outside the allowlists, spaces that are not Box,
    or an action map that is not valid or not on an action space [-1, 1]^n. ``action_map``
    (``None``: the identity) is recorded, with format version 2, unless it is the identity."""
    if algo not in POLICY_CLASS_NAMES:
        raise ValueError(f"export: algo must be one of {sorted(POLICY_CLASS_NAMES)}, got {algo!r}")
    if not _is_plain(jsonable(env_kwargs)):
        raise ValueError(f"export: env_kwargs must be plain JSON data, got {env_kwargs!r}")
    mapped = action_map_json(parse_action_map(action_map, "export: action_map"))
    if mapped is not None:
        _check_unit_box(action_space, "export: action_map")
    projection = check_projection(
        "none" if residual_projection is None else residual_projection,
        "export: residual_projection",
    )
    if projection != "none" and residual is None:
        raise ValueError("export: residual_projection: only for a residual agent")
    meta = {
        "format": FORMAT,
        "format_version": 3 if projection != "none" else (1 if mapped is None else 2),
        "algo": algo,
        "env_id": env_id,
        "env_kwargs": env_kwargs,
        "policy_class": POLICY_CLASS_NAMES[algo],
        "policy_kwargs": _policy_kwargs_from_json(policy_kwargs, "export"),
        "observation_space": _box_to_json(observation_space, "observation_space"),
        "action_space": _box_to_json(action_space, "action_space"),
        "num_timesteps": int(num_timesteps),
        "residual": residual,
        "residual_scale": residual_scale,
        "memory": check_memory(memory),
    }
    if mapped is not None:
        meta["action_map"] = mapped
    if projection != "none":
        meta["residual_projection"] = projection
    return meta


def _check_unit_box(space: spaces.Space, where: str) -> None:
    """A map sends [-1, 1] into [-1, 1]: the action space must be that box."""
    if not (
        isinstance(space, spaces.Box) and np.all(space.low == -1.0) and np.all(space.high == 1.0)
    ):
        raise ValueError(f"{where}: needs the action space [-1, 1]^n, got {space}")


def write_agent_files(
    out_dir: str | Path,
    meta: dict[str, Any],
    state: dict[str, np.ndarray],
    normalization: ObsNormalization | None,
) -> Path:
    """Write an agent directory: ``meta`` (from :func:`agent_json`) as ``agent.json``,
    ``state`` (the SB3 policy's ``state_dict`` as float32 arrays) as safetensors and the
    normalization. Each file is replaced atomically, ``agent.json`` last, so a directory
    with an ``agent.json`` is complete. Returns ``out_dir``."""
    out = Path(out_dir)
    arrays = {k: np.ascontiguousarray(v) for k, v in state.items()}
    blob = save_safetensors(arrays, metadata={"format": FORMAT, "algo": str(meta["algo"])})
    atomic_write(out / WEIGHTS_FILE, lambda tmp: tmp.write_bytes(blob))
    if normalization is not None:
        write_json(out / NORMALIZATION_FILE, normalization.to_json())
    else:
        (out / NORMALIZATION_FILE).unlink(missing_ok=True)
    write_json(out / AGENT_FILE, meta)
    return out


def export_agent(
    policy: BasePolicy,
    algo: str,
    out_dir: str | Path,
    *,
    env_id: str,
    env_kwargs: dict[str, Any],
    normalization: ObsNormalization | None,
    num_timesteps: int,
    residual: str | None = None,
    residual_scale: float | None = None,
    memory: str | None = None,
    action_map: ActionMap | dict[str, Any] | None = None,
    residual_projection: str | None = None,
) -> Path:
    """Write ``policy`` (an SB3 policy of ``algo``) to ``out_dir`` in this format (see
    :func:`write_agent_files`); ``action_map``: the map the agent was trained with (its
    output is the policy's before the map). Returns ``out_dir``."""
    if algo not in POLICY_CLASS_NAMES:
        raise ValueError(f"export: algo must be one of {sorted(POLICY_CLASS_NAMES)}, got {algo!r}")
    cls = _sb3_classes()["POLICY_CLASSES"][algo]
    if type(policy) is not cls:
        raise ValueError(
            f"export: a {algo} agent must have a {cls.__name__}, got {type(policy).__name__}"
        )
    meta = agent_json(
        algo,
        env_id=env_id,
        env_kwargs=env_kwargs,
        policy_kwargs=policy_kwargs_json(policy),
        observation_space=policy.observation_space,
        action_space=policy.action_space,
        num_timesteps=num_timesteps,
        residual=residual,
        residual_scale=residual_scale,
        memory=memory,
        action_map=action_map,
        residual_projection=residual_projection,
    )
    state = {k: v.detach().cpu().numpy() for k, v in policy.state_dict().items()}
    return write_agent_files(out_dir, meta, state, normalization)


# -- the manifest --------------------------------------------------------------------------


def sha256(data: bytes) -> str:
    """The hex SHA-256 digest of ``data``."""
    return hashlib.sha256(data).hexdigest()


def write_manifest(root: str | Path) -> Path:
    """Write ``root/MANIFEST.json``: the SHA-256 of every file of every agent directory
    (a subdirectory with an ``agent.json``) under ``root``."""
    root = Path(root)
    files: dict[str, str] = {}
    for agent_dir in sorted(p for p in root.iterdir() if (p / AGENT_FILE).is_file()):
        for f in sorted(agent_dir.rglob("*")):
            if f.is_file() and not f.name.startswith("."):
                files[f.relative_to(root).as_posix()] = sha256(f.read_bytes())
    return write_json(
        root / MANIFEST_FILE, {"format": MANIFEST_FORMAT, "algorithm": "sha256", "files": files}
    )


def _manifest_entries(agent_dir: Path) -> dict[str, str] | None:
    """The manifest's entries for ``agent_dir`` (names relative to it), or ``None`` when
    no manifest lies beside it."""
    path = agent_dir.parent / MANIFEST_FILE
    if not path.is_file():
        return None
    data = _read_json_object(path)
    files = data.get("files")
    if data.get("format") != MANIFEST_FORMAT or not isinstance(files, dict):
        raise ValueError(f"policy: {path} is not a {MANIFEST_FORMAT} file (no 'files' map)")
    prefix = agent_dir.name + "/"
    entries = {k[len(prefix) :]: v for k, v in files.items() if k.startswith(prefix)}
    if not entries:
        raise ValueError(f"policy: {agent_dir} is not listed in {path}")
    return entries


def verify_manifest(agent_dir: str | Path) -> bool:
    """Check every file the manifest beside ``agent_dir`` lists for it; ``ValueError``
    naming the file on a mismatch or a missing file. ``False`` when there is no manifest."""
    agent_dir = Path(agent_dir)
    entries = _manifest_entries(agent_dir)
    if entries is None:
        return False
    for name, digest in entries.items():
        f = agent_dir / name
        if not f.is_file():
            raise ValueError(f"policy: {f} is listed in {MANIFEST_FILE} but missing")
        if sha256(f.read_bytes()) != digest:
            raise ValueError(
                f"policy: {f} does not match its SHA-256 in {agent_dir.parent / MANIFEST_FILE} "
                "(changed or corrupt); refusing to load it"
            )
    return True


# -- reading ---------------------------------------------------------------------------------


def _read_json_object(path: Path, data: bytes | None = None) -> dict[str, Any]:
    """A JSON object from ``path`` (or its bytes); ``ValueError`` naming the file otherwise."""
    try:
        value = json.loads(path.read_bytes() if data is None else data)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"policy: {path} is not valid JSON: {exc}") from None
    if not isinstance(value, dict):
        raise ValueError(f"policy: {path} must hold a JSON object, got {type(value).__name__}")
    return value


def _box_from_json(data: Any, path: Path, name: str) -> spaces.Box:
    if not isinstance(data, dict) or data.get("type") != "Box":
        raise ValueError(f"policy: {path}: {name} must be a Box space object")
    dtype = data.get("dtype")
    if dtype not in ("float32", "float64"):
        raise ValueError(f"policy: {path}: {name}.dtype must be float32 or float64, got {dtype!r}")
    shape = data.get("shape")
    if not isinstance(shape, list) or not all(
        isinstance(n, int) and not isinstance(n, bool) and n > 0 for n in shape
    ):
        raise ValueError(f"policy: {path}: {name}.shape must be a list of positive integers")
    bounds = []
    for key in ("low", "high"):
        raw = data.get(key)
        if not isinstance(raw, list) or len(raw) != math.prod(shape):
            raise ValueError(f"policy: {path}: {name}.{key} must be {math.prod(shape)} numbers")
        values = []
        for v in raw:
            if v in ("inf", "-inf"):
                values.append(float(v))
            elif isinstance(v, (int, float)) and not isinstance(v, bool):
                values.append(float(v))
            else:
                raise ValueError(f"policy: {path}: {name}.{key} must hold numbers, got {v!r}")
        bounds.append(np.array(values, dtype=np.dtype(dtype)).reshape(shape))
    if np.any(bounds[0] > bounds[1]):
        raise ValueError(f"policy: {path}: {name}.low exceeds {name}.high")
    return spaces.Box(bounds[0], bounds[1], shape=tuple(shape), dtype=np.dtype(dtype))


def _policy_kwargs_from_json(data: Any, where: str) -> dict[str, Any]:
    """``policy_kwargs`` checked: plain data, classes named from the allowlists; errors
    start with ``where`` (the file)."""
    if not isinstance(data, dict) or not _is_plain(data):
        raise ValueError(f"{where}: policy_kwargs must be a JSON object of plain data")
    for key, allowed in CLASS_ARGUMENT_NAMES.items():
        if key in data and data[key] not in allowed:
            raise ValueError(f"{where}: {key} must be one of {sorted(allowed)}, got {data[key]!r}")
    for key in _NOT_STORED:
        if key in data:
            raise ValueError(f"{where}: policy_kwargs must not set {key!r}")
    return dict(data)


def _constant_schedule(_: float) -> float:
    # Only the optimizers built with the policy read it; predictions never do.
    return 0.0


def build_policy(
    algo: str,
    policy_kwargs: dict[str, Any],
    observation_space: spaces.Box,
    action_space: spaces.Box,
    state: dict[str, np.ndarray],
    path: Path,
) -> BasePolicy:
    """The SB3 policy of ``algo`` with these arguments (as ``agent.json`` holds them) and
    weights, on the CPU, in eval mode. Needs torch and SB3."""
    import torch

    classes = _sb3_classes()
    cls = classes["POLICY_CLASSES"][algo]
    kwargs = {
        k: classes["class_arguments"][k][v] if k in CLASS_ARGUMENT_NAMES else v
        for k, v in policy_kwargs.items()
    }
    # Building initializes weights from torch's global generator: keep the caller's stream.
    with torch.random.fork_rng(devices=[]):
        try:
            policy = cls(
                observation_space=observation_space,
                action_space=action_space,
                lr_schedule=_constant_schedule,
                **kwargs,
            )
        except (TypeError, ValueError, KeyError, AssertionError) as exc:
            raise ValueError(
                f"policy: {path}: cannot build a {cls.__name__} from policy_kwargs: {exc}"
            ) from None
    tensors: dict[str, torch.Tensor] = {k: torch.from_numpy(np.array(v)) for k, v in state.items()}
    try:
        policy.load_state_dict(tensors, strict=True)
    except RuntimeError as exc:
        raise ValueError(
            f"policy: {path.parent / WEIGHTS_FILE} does not fit the architecture of {path}: {exc}"
        ) from None
    policy.set_training_mode(False)
    return policy


def read_agent_files(
    agent_dir: str | Path,
) -> tuple[AgentMetadata, dict[str, np.ndarray], ObsNormalization | None]:
    """Read an agent directory of this format: metadata, weights (the SB3 ``state_dict``
    as numpy arrays, by name) and normalization. Needs neither torch nor SB3.

    Nothing is unpickled. Checks the manifest beside the directory first, if there is
    one, and hashes the very bytes it then parses. Every problem is a ``ValueError``
    naming the file and what is wrong with it.
    """
    agent_dir = Path(agent_dir)
    entries = _manifest_entries(agent_dir)
    if entries is not None:
        verify_manifest(agent_dir)

    def read(name: str) -> bytes:
        path = agent_dir / name
        data = path.read_bytes()
        if entries is not None and entries.get(name) != sha256(data):
            raise ValueError(
                f"policy: {path} is not covered by {agent_dir.parent / MANIFEST_FILE} "
                "(missing from it or changed); refusing to load it"
            )
        return data

    meta_path = agent_dir / AGENT_FILE
    meta = _read_json_object(meta_path, read(AGENT_FILE))
    if meta.get("format") != FORMAT:
        raise ValueError(f"policy: {meta_path}: 'format' must be {FORMAT!r}")
    version = meta.get("format_version")
    if isinstance(version, bool) or version not in FORMAT_VERSIONS:
        raise ValueError(
            f"policy: {meta_path}: format_version {version!r} is not supported "
            f"(this cmg-gym reads {', '.join(map(str, FORMAT_VERSIONS))})"
        )
    algo = meta.get("algo")
    if algo not in POLICY_CLASS_NAMES:
        raise ValueError(f"policy: {meta_path}: algo must be one of {sorted(POLICY_CLASS_NAMES)}")
    if meta.get("policy_class") != POLICY_CLASS_NAMES[algo]:
        raise ValueError(
            f"policy: {meta_path}: policy_class must be {POLICY_CLASS_NAMES[algo]} "
            f"for {algo}, got {meta.get('policy_class')!r}"
        )
    env_id = meta.get("env_id")
    env_kwargs = meta.get("env_kwargs")
    if not isinstance(env_id, str) or not isinstance(env_kwargs, dict):
        raise ValueError(f"policy: {meta_path}: needs 'env_id' (str) and 'env_kwargs' (object)")
    obs_space = _box_from_json(meta.get("observation_space"), meta_path, "observation_space")
    act_space = _box_from_json(meta.get("action_space"), meta_path, "action_space")
    residual, scale = meta.get("residual"), meta.get("residual_scale")
    if residual is not None and (
        not isinstance(residual, str)
        or isinstance(scale, bool)
        or not isinstance(scale, (int, float))
    ):
        raise ValueError(f"policy: {meta_path}: a residual agent needs a base name and a scale")
    projection = check_projection(
        meta.get("residual_projection", "none"), f"policy: {meta_path}: residual_projection"
    )
    if projection != "none" and residual is None:
        raise ValueError(f"policy: {meta_path}: residual_projection without a residual base")
    steps = meta.get("num_timesteps", 0)
    if isinstance(steps, bool) or not isinstance(steps, int):
        raise ValueError(f"policy: {meta_path}: num_timesteps must be an integer")
    kwargs = _policy_kwargs_from_json(meta.get("policy_kwargs"), f"policy: {meta_path}")
    memory = check_memory(meta.get("memory"), f"policy: {meta_path}: memory")
    where = f"policy: {meta_path}: action_map"
    action_map = parse_action_map(meta.get("action_map"), where)
    if not action_map.is_identity:
        _check_unit_box(act_space, where)

    weights_path = agent_dir / WEIGHTS_FILE
    if not weights_path.is_file():
        raise ValueError(f"policy: {weights_path} is missing (needed by {meta_path})")
    blob = read(WEIGHTS_FILE)
    try:
        state = load_safetensors(blob)
    except Exception as exc:  # safetensors raises its own error types for bad bytes
        raise ValueError(
            f"policy: {weights_path} is not a readable safetensors file: {exc}"
        ) from None

    norm_path = agent_dir / NORMALIZATION_FILE
    normalization = None
    if norm_path.is_file():
        normalization = ObsNormalization.from_json(
            _read_json_object(norm_path, read(NORMALIZATION_FILE)), norm_path, obs_space.shape
        )
    metadata = AgentMetadata(
        algo=algo,
        env_id=env_id,
        env_kwargs=env_kwargs,
        observation_space=obs_space,
        action_space=act_space,
        num_timesteps=steps,
        residual=residual,
        residual_scale=None if residual is None else float(scale),
        memory=memory,
        source=str(agent_dir),
        policy_kwargs=kwargs,
        action_map=action_map,
        residual_projection=projection,
    )
    return metadata, state, normalization


def read_agent(
    agent_dir: str | Path,
) -> tuple[AgentMetadata, BasePolicy, ObsNormalization | None]:
    """Read an agent directory of this format as SB3 sees it: metadata, the SB3 policy
    (rebuilt with torch) and normalization. See :func:`read_agent_files`."""
    meta, state, normalization = read_agent_files(agent_dir)
    policy = build_policy(
        meta.algo,
        meta.policy_kwargs,
        meta.observation_space,
        meta.action_space,
        state,
        Path(agent_dir) / AGENT_FILE,
    )
    return meta, policy, normalization


def read_agent_env(agent_dir: str | Path) -> tuple[str, dict[str, Any]]:
    """``(env_id, env_kwargs)`` an agent directory was trained with, from ``agent.json``."""
    path = Path(agent_dir) / AGENT_FILE
    meta = _read_json_object(path)
    env_id, env_kwargs = meta.get("env_id"), meta.get("env_kwargs")
    if not isinstance(env_id, str) or not isinstance(env_kwargs, dict):
        raise ValueError(f"policy: {path}: needs 'env_id' (str) and 'env_kwargs' (object)")
    return env_id, env_kwargs


def model_exporter(
    algo: str,
    env_id: str,
    env_kwargs: dict[str, Any],
    residual: str | None,
    scale: float | None,
    memory: str | None = None,
    action_map: ActionMap | None = None,
    residual_projection: str | None = None,
) -> Callable[[BaseAlgorithm, str | Path], Path]:
    """``export(model, out_dir)`` for the models of one run: its policy, its
    ``VecNormalize`` statistics and the run's env, residual, memory and action map."""

    def export(model: BaseAlgorithm, out_dir: str | Path) -> Path:
        return export_agent(
            model.policy,
            algo,
            out_dir,
            env_id=env_id,
            env_kwargs=env_kwargs,
            normalization=ObsNormalization.from_vec_normalize(model.get_vec_normalize_env()),
            num_timesteps=model.num_timesteps,
            residual=residual,
            residual_scale=scale,
            memory=memory,
            action_map=action_map,
            residual_projection=residual_projection,
        )

    return export

"""Train Stable-Baselines3 agents on cmg-gym envs from RL Zoo style YAML configs.

A run directory holds everything needed to use, inspect or continue a run:

``config.yml`` (the hyperparameters used, RL Zoo layout: one top-level key, the env
id), ``run.json`` (algo, env id and kwargs, seed, envs, residual base, action map,
command lines), the final agent in the safe format of :mod:`training.agents.format`
(``agent.json``, ``policy.safetensors``, ``normalization.json``: what
:func:`training.agents.loading.load_policy` loads) and in SB3's own (``model.zip``,
``vecnormalize.pkl``), ``best/`` (the best agent on the evaluation set, both formats),
``checkpoints/`` (``model_<steps>_steps.zip`` with its
``model_vecnormalize_<steps>_steps.pkl`` and, off-policy, the latest replay buffer),
``tb/`` (TensorBoard), ``eval/evaluations.npz`` and ``summary.json``.

``--resume`` reads the checkpoints, which are SB3 pickles: it trusts them as the
user's own run's files, and says so. ``--init-from AGENT_DIR`` starts a new run from a
trained agent's weights and observation statistics, read from its safe format (nothing
unpickled): fine-tuning, e.g. a nominal agent under domain randomization.

Config keys beyond the Zoo's: ``action_map`` (``dict(kind='cubic', scale=0.02)`` or a
mapping; :mod:`training.agents.action_map`), the map from the agent's output to the env's
action, applied in the training env (:class:`~training.learning.vec_env.ActionMapVecEnv`)
so that SB3 learns in the agent's units, and recorded in ``run.json`` and ``agent.json``;
``memory``; ``imitation`` (:class:`~training.learning.imitation.ImitationConfig`);
``critic_warmup``; ``tasks`` (RL over a mixture of env kwargs,
:class:`~training.learning.vec_env.MixtureVecEnv`) and ``freeze_obs_normalization``
(:attr:`TrainSpec.tasks`, :attr:`TrainSpec.freeze_obs_normalization`). ``env_kwargs`` may
set the cluster and the spacecraft as mappings of their fields (``cluster:
{max_gimbal_rate: 0.05}``, :func:`cmg_gym.config.make_config`), which the run records as
given (JSON) and every env of the run builds into the dataclass.
"""

from __future__ import annotations

import ast
import copy
import dataclasses
import math
import os
import re
import shlex
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import yaml
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import (
    BaseCallback,
    CallbackList,
    CheckpointCallback,
    EvalCallback,
)
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.noise import NormalActionNoise
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.vec_env import (
    DummyVecEnv,
    SubprocVecEnv,
    VecEnv,
    VecMonitor,
    VecNormalize,
)

from baselines.evaluation import MIN_MEASURE_TARGET, EvaluationResult, evaluate
from cmg_gym.io import atomic_write, read_json_object, write_json
from training.agents.action_map import (
    IDENTITY,
    ZOO_WRAPPER,
    ActionMap,
    ActionMapWrapper,
    action_map_json,
    parse_action_map,
)
from training.agents.format import (
    ACTIVATIONS,
    AGENT_FILE,
    ALGOS,
    WEIGHTS_FILE,
    ObsNormalization,
    model_exporter,
    read_agent,
    sha256,
)
from training.agents.loading import acting_env, cmg_env_ids, load_policy, trained_env
from training.agents.memory import check_memory
from training.learning.imitation import (
    Demonstrations,
    ImitationConfig,
    agent_labels,
    clean_expert_rollouts,
    dagger,
    deterministic_action,
    expert_tasks,
    normalization_of,
    rollout_tasks,
)
from training.learning.residual import (
    DEFAULT_SCALE,
    ResidualVecEnv,
    ResidualWrapper,
    check_projection,
    check_scale,
)
from training.learning.vec_env import (
    ENV_ID,
    ActionMapVecEnv,
    FrozenRunningMeanStd,
    MemoryVecEnv,
    MixtureVecEnv,
    SB3VecEnv,
)

CONFIG_DIR = Path(__file__).parent.parent / "configs"
RESIDUAL_WRAPPER = "training.residual.ResidualWrapper"
VEC_BACKENDS = ("native", "subproc", "dummy")
EVAL_SEED = 10_000
"""Seed of the fixed evaluation set (disjoint from training seeds 0..n_envs-1)."""


DEFAULT_CONFIGS = {"ppo": "ppo_v1"}
"""Configs used when none is given, where it is not ``<algo>.yml``: PPO's is the shipped
nominal agents' (CMGSlew-v1); ``ppo.yml`` is the retired CMGSlew-v0 one."""


def default_config_path(algo: str, residual: bool) -> Path:
    """``training/configs/<algo>_residual.yml``, else :data:`DEFAULT_CONFIGS`'s or
    ``<algo>.yml``."""
    if residual:
        return CONFIG_DIR / f"{algo}_residual.yml"
    return CONFIG_DIR / f"{DEFAULT_CONFIGS.get(algo, algo)}.yml"


def read_env_config(path: str | os.PathLike[str]) -> tuple[str, dict[str, Any]]:
    """``(env id, hyperparameters)`` of an RL Zoo hyperparameter file: its single
    top-level key is a cmg-gym env id (e.g. ``CMGSlew-v0``)."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"config: no such file {p}")
    with p.open() as fh:
        try:
            data = yaml.safe_load(fh)
        except yaml.YAMLError as exc:
            raise ValueError(f"config {p}: not valid YAML: {exc}") from None
    ids = ", ".join(cmg_env_ids())
    if not isinstance(data, dict) or len(data) != 1:
        keys = list(data) if isinstance(data, dict) else type(data).__name__
        raise ValueError(
            f"config {p}: expected one top-level key, the env id ({ids}; RL Zoo layout), got {keys}"
        )
    env_id, hp = next(iter(data.items()))
    if env_id not in cmg_env_ids():
        raise ValueError(f"config {p}: top-level key {env_id!r} is not a cmg-gym env id ({ids})")
    if not isinstance(hp, dict):
        raise ValueError(f"config {p}: {env_id!r} must map hyperparameter names to values")
    return env_id, copy.deepcopy(hp)


def read_config(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The hyperparameters of an RL Zoo hyperparameter file (see :func:`read_env_config`)."""
    return read_env_config(path)[1]


def _schedule(value: Any, name: str) -> Any:
    """RL Zoo's ``lin_<x>`` strings: linear decay from x to 0 over training."""
    if isinstance(value, str):
        m = re.fullmatch(r"lin_([0-9.eE+-]+)", value)
        if m is None:
            raise ValueError(f"{name}: expected a number or 'lin_<number>', got {value!r}")
        start = float(m.group(1))
        return lambda progress_remaining: progress_remaining * start
    return value


def _eval_kwargs(text: str, name: str) -> dict[str, Any]:
    """Read an RL Zoo ``policy_kwargs``-style string, ``dict(net_arch=[64, 64],
    activation_fn=nn.Tanh)``, without running it: only ``dict(...)`` with keyword
    arguments, ``{...}``, lists, tuples, numbers, strings, ``True``/``False``/``None`` and
    ``nn.<activation>`` (the activations the safe agent format knows) are accepted."""

    def value(node: ast.AST) -> Any:
        if isinstance(node, ast.Constant) and isinstance(
            node.value, (int, float, str, bool, type(None))
        ):
            return node.value
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
            inner = value(node.operand)
            if isinstance(inner, (int, float)) and not isinstance(inner, bool):
                return -inner if isinstance(node.op, ast.USub) else inner
        if isinstance(node, (ast.List, ast.Tuple)):
            items = [value(e) for e in node.elts]
            return items if isinstance(node, ast.List) else tuple(items)
        if isinstance(node, ast.Dict) and all(k is not None for k in node.keys):
            return {value(k): value(v) for k, v in zip(node.keys, node.values, strict=True)}
        if (
            isinstance(node, ast.Call)
            and isinstance(node.func, ast.Name)
            and node.func.id == "dict"
            and not node.args
            and all(k.arg is not None for k in node.keywords)
        ):
            return {k.arg: value(k.value) for k in node.keywords}
        if (
            isinstance(node, ast.Attribute)
            and isinstance(node.value, ast.Name)
            and node.value.id == "nn"
            and node.attr in ACTIVATIONS
        ):
            return ACTIVATIONS[node.attr]
        raise ValueError(f"{ast.unparse(node)!r} is not allowed here")

    try:
        result = value(ast.parse(text.strip(), mode="eval").body)
    except (SyntaxError, ValueError) as exc:
        raise ValueError(
            f"{name}: cannot read {text!r}: {exc} (allowed: dict(...), lists, numbers, "
            f"strings, True/False/None, nn.{{{', '.join(sorted(ACTIVATIONS))}}})"
        ) from None
    if not isinstance(result, dict):
        raise ValueError(f"{name}: expected a dict, got {result!r}")
    return result


@dataclass
class TrainSpec:
    """A config file's contents split into what builds the env and what builds the model."""

    algo: str
    n_timesteps: int
    n_envs: int
    policy: str
    env_kwargs: dict[str, Any]
    normalize: dict[str, Any] | None
    residual: str | None
    residual_scale: float
    algo_kwargs: dict[str, Any] = field(default_factory=dict)
    env_id: str = ENV_ID
    noise_std: float | None = None
    """Standard deviation of Gaussian action noise (``noise_type: normal``), off-policy."""
    memory: str | None = None
    """What the agent remembers between steps (:data:`training.agents.memory.MEMORY_KINDS`)."""
    imitation: ImitationConfig | None = None
    """Learning from an expert before RL (behaviour cloning, DAgger; :mod:`training.learning.imitation`)."""
    action_map: ActionMap = IDENTITY
    """From the agent's output to the env's action (:mod:`training.agents.action_map`)."""
    critic_warmup: int = 0
    """PPO rollouts at the start in which only the critic learns (the actor and its
    exploration frozen): a residual agent's critic learns the base policy's values before
    the correction moves. With ``imitation``, that section's own ``critic_warmup``."""
    residual_projection: str = "none"
    """What the residual correction may do (:data:`training.agents.residual.PROJECTIONS`):
    ``"null"`` keeps it to torque-free gimbal motion; the ``projection`` kwarg of the
    config's residual ``env_wrapper``."""
    tasks: list[dict[str, Any]] = field(default_factory=list)
    """RL over a mixture: env kwargs laid over ``env_kwargs`` for each task, the training
    env's ``n_envs`` split evenly among them (:class:`training.learning.vec_env.MixtureVecEnv`;
    the native vec env only). Empty: the env of ``env_kwargs`` alone. The evaluation env
    stays that one."""
    freeze_obs_normalization: bool = False
    """Hold the observation statistics fixed during RL
    (:class:`training.learning.vec_env.FrozenRunningMeanStd`): those an ``--init-from``
    agent or the imitation phase set. Rewards are still normalized as configured."""

    @classmethod
    def from_hyperparams(
        cls, algo: str, hp: dict[str, Any], residual: str | None = None, env_id: str = ENV_ID
    ) -> TrainSpec:
        """Parse RL Zoo hyperparameters for ``env_id``; ``residual`` overrides the config's
        residual base."""
        if algo not in ALGOS:
            raise ValueError(f"algo: expected one of {sorted(ALGOS)}, got {algo!r}")
        hp = copy.deepcopy(hp)
        hp_keys = set(hp)
        n_timesteps = int(float(hp.pop("n_timesteps", 100_000)))
        n_envs = int(hp.pop("n_envs", 1))
        if n_timesteps < (0 if "imitation" in hp else 1) or n_envs < 1:
            raise ValueError(
                "config: n_envs must be >= 1 and n_timesteps >= 1 (>= 0 with imitation: "
                "an agent from the expert alone)"
            )
        policy = hp.pop("policy", "MlpPolicy")
        env_kwargs = dict(hp.pop("env_kwargs", None) or {})
        acting_env(env_id, env_kwargs)  # validate now, with the argument's name in the error
        normalize = hp.pop("normalize", False)
        if isinstance(normalize, str):
            normalize = _eval_kwargs(normalize, "normalize")
        elif normalize is True:
            normalize = {}
        elif normalize is False:
            normalize = None
        elif not isinstance(normalize, dict):
            raise ValueError(f"normalize: expected bool, dict or string, got {normalize!r}")
        if normalize is not None and "gamma" in hp:
            normalize = {**normalize, "gamma": hp["gamma"]}
        base, scale, projection = None, DEFAULT_SCALE, "none"
        wrappers = hp.pop("env_wrapper", None)
        items = wrappers if isinstance(wrappers, list) else ([wrappers] if wrappers else [])
        wrapped_map = None
        for k, w in enumerate(items):
            name, kwargs = next(iter(w.items())) if isinstance(w, dict) else (w, {})
            if name == ZOO_WRAPPER and k == len(items) - 1:
                # the RL Zoo's form of the action_map key (the Zoo passes unknown keys
                # to the algorithm): last, outside the residual wrapper
                wrapped_map = parse_action_map(kwargs or {}, f"env_wrapper: {ZOO_WRAPPER}")
                continue
            if name != RESIDUAL_WRAPPER:
                raise ValueError(
                    f"env_wrapper: only {RESIDUAL_WRAPPER}, then {ZOO_WRAPPER} last, are "
                    f"supported by cmg-gym train, got {name!r}"
                )
            unknown = sorted(set(kwargs or {}) - {"base", "scale", "projection"})
            if unknown:
                raise ValueError(
                    f"env_wrapper: {RESIDUAL_WRAPPER}: unknown argument(s) {unknown}; "
                    "known: base, scale, projection"
                )
            base = (kwargs or {}).get("base", "reference")
            scale = check_scale((kwargs or {}).get("scale", DEFAULT_SCALE))
            projection = check_projection(
                (kwargs or {}).get("projection", "none"),
                f"env_wrapper: {RESIDUAL_WRAPPER}: projection",
            )
        if residual is not None:
            base = residual
        if "policy_kwargs" in hp and isinstance(hp["policy_kwargs"], str):
            hp["policy_kwargs"] = _eval_kwargs(hp["policy_kwargs"], "policy_kwargs")
        for key in ("learning_rate", "clip_range"):
            if key in hp:
                hp[key] = _schedule(hp[key], key)
        if "train_freq" in hp and isinstance(hp["train_freq"], list):
            hp["train_freq"] = tuple(hp["train_freq"])
        memory = check_memory(hp.pop("memory", None))
        freeze = hp.pop("freeze_obs_normalization", False)
        if not isinstance(freeze, bool):
            raise ValueError(f"freeze_obs_normalization: expected true or false, got {freeze!r}")
        if freeze and not (normalize is not None and normalize.get("norm_obs", True)):
            raise ValueError("freeze_obs_normalization: needs normalize with norm_obs")
        tasks = hp.pop("tasks", None) or []
        if not isinstance(tasks, list) or not all(isinstance(t, dict) for t in tasks):
            raise ValueError(f"tasks: expected a list of env-kwarg mappings, got {tasks!r}")
        if tasks and base is not None:
            raise ValueError("tasks: not with a residual agent (its base is built for one env)")
        if len(tasks) > n_envs:
            raise ValueError(f"tasks: n_envs {n_envs} cannot cover {len(tasks)} tasks")
        action_map = hp.pop("action_map", None)
        if isinstance(action_map, str):
            action_map = _eval_kwargs(action_map, "action_map")
        action_map = parse_action_map(action_map, "config: action_map")
        if wrapped_map is not None:
            if "action_map" in hp_keys:
                raise ValueError(f"action_map: given twice, as a key and as {ZOO_WRAPPER}")
            action_map = wrapped_map
        imitation = hp.pop("imitation", None)
        if imitation is not None:
            imitation = ImitationConfig.from_dict(imitation)
            imitation.memory = memory
            if base is not None:
                raise ValueError("imitation: not with a residual agent")
            if algo != "ppo":
                raise ValueError(f"imitation: implemented for ppo, not {algo}")
        critic_warmup = hp.pop("critic_warmup", 0)
        if (
            isinstance(critic_warmup, bool)
            or not isinstance(critic_warmup, int)
            or critic_warmup < 0
        ):
            raise ValueError(
                f"critic_warmup: expected a whole number of rollouts >= 0, got {critic_warmup!r}"
            )
        if critic_warmup and algo != "ppo":
            raise ValueError(f"critic_warmup: implemented for ppo, not {algo}")
        if critic_warmup and imitation is not None:
            raise ValueError("critic_warmup: give it in the imitation section with imitation")
        noise_type, noise_std = hp.pop("noise_type", None), hp.pop("noise_std", None)
        if noise_type is not None:
            if noise_type != "normal":
                raise ValueError(f"noise_type: only 'normal' is supported, got {noise_type!r}")
            if isinstance(noise_std, bool) or not isinstance(noise_std, (int, float)):
                raise ValueError(f"noise_std: expected a number, got {noise_std!r}")
        return cls(
            algo=algo,
            n_timesteps=n_timesteps,
            n_envs=n_envs,
            policy=policy,
            env_kwargs=env_kwargs,
            normalize=normalize,
            residual=base,
            residual_scale=scale,
            algo_kwargs=hp,
            env_id=env_id,
            noise_std=None if noise_type is None else float(noise_std),
            memory=memory,
            imitation=imitation,
            action_map=action_map,
            critic_warmup=critic_warmup,
            residual_projection=projection,
            tasks=tasks,
            freeze_obs_normalization=freeze,
        )

    def algo_arguments(self, action_space: Any) -> dict[str, Any]:
        """The algorithm's keyword arguments, action noise (sized by the env) included."""
        kwargs = dict(self.algo_kwargs)
        if self.noise_std is not None:
            shape = action_space.shape
            kwargs["action_noise"] = NormalActionNoise(
                np.zeros(shape), self.noise_std * np.ones(shape)
            )
        return kwargs


def _wrap_env(env: Any, spec: TrainSpec) -> Any:
    """One env of a spec with its residual wrapper and, outside it, its action map (the
    ``wrapper_class`` of the subproc and dummy backends; picklable through ``partial``)."""
    if spec.residual is not None:
        env = ResidualWrapper(
            env, base=spec.residual, scale=spec.residual_scale,
            projection=spec.residual_projection,
        )  # fmt: skip
    if not spec.action_map.is_identity:
        env = ActionMapWrapper(env, spec.action_map.kind, spec.action_map.scale)
    return env


def _wrap_vec_env(venv: SB3VecEnv, spec: TrainSpec) -> VecEnv:
    """A native batched env with the spec's residual wrapper and action map (outside)."""
    out: VecEnv = venv
    if spec.residual is not None:
        out = ResidualVecEnv(
            out, venv.config, spec.residual, spec.residual_scale, spec.residual_projection
        )
    if not spec.action_map.is_identity:  # no wrapper at all for the identity: as before
        out = ActionMapVecEnv(out, spec.action_map)
    return out


def make_env(spec: TrainSpec, n_envs: int, seed: int | None, backend: str = "native") -> VecEnv:
    """The monitored (not yet normalized) SB3 env of a spec, on the chosen backend."""
    if backend not in VEC_BACKENDS:
        raise ValueError(f"vec env: expected one of {VEC_BACKENDS}, got {backend!r}")
    if spec.tasks and backend != "native":
        raise ValueError(f"tasks: only with the native vec env, not {backend!r}")
    if backend == "native":
        base: SB3VecEnv | MixtureVecEnv = (
            MixtureVecEnv.of_tasks(n_envs, spec.env_id, spec.env_kwargs, spec.tasks)
            if spec.tasks
            else SB3VecEnv(n_envs, env_id=spec.env_id, **spec.env_kwargs)
        )
        venv: VecEnv = _wrap_vec_env(base, spec)
        venv = VecMonitor(venv)
        if spec.memory is not None:
            venv = MemoryVecEnv(venv, spec.memory)
    else:
        if spec.memory is not None:
            raise ValueError(f"memory: only with the native vec env, not {backend!r}")
        wrapped = spec.residual is not None or not spec.action_map.is_identity
        venv = make_vec_env(
            spec.env_id,
            n_envs=n_envs,
            env_kwargs=spec.env_kwargs,
            wrapper_class=_wrap_env if wrapped else None,
            wrapper_kwargs={"spec": spec} if wrapped else None,
            vec_env_cls=SubprocVecEnv if backend == "subproc" else DummyVecEnv,
        )
    if seed is not None:
        venv.seed(seed)
    return venv


class FixedSeedVecEnv(SB3VecEnv):
    """An :class:`SB3VecEnv` that reseeds with the same seed at every ``reset()``, so each
    evaluation of ``EvalCallback`` runs the same episodes."""

    def __init__(self, num_envs: int, seed: int, env_id: str = ENV_ID, **env_kwargs: Any) -> None:
        super().__init__(num_envs, env_id=env_id, **env_kwargs)
        self.fixed_seed = seed

    def reset(self) -> np.ndarray:
        self.seed(self.fixed_seed)
        return super().reset()


def make_eval_env(spec: TrainSpec, episodes: int, seed: int = EVAL_SEED) -> VecEnv:
    """One episode per sub-env of a fixed seeded set, raw rewards, frozen normalization."""
    venv: VecEnv = _wrap_vec_env(
        FixedSeedVecEnv(episodes, seed, spec.env_id, **spec.env_kwargs), spec
    )
    venv = VecMonitor(venv)
    if spec.memory is not None:
        venv = MemoryVecEnv(venv, spec.memory)
    if spec.normalize is not None:
        venv = VecNormalize(venv, training=False, norm_reward=False, **_obs_norm(spec))
    return venv


def _obs_norm(spec: TrainSpec) -> dict[str, Any]:
    keep = ("norm_obs", "clip_obs", "epsilon")
    return {k: v for k, v in (spec.normalize or {}).items() if k in keep}


def _replace(save: Any, path: Path) -> None:
    """Write through ``save(tmp)`` then rename, so a kill never leaves a truncated file."""
    atomic_write(path, lambda tmp: save(str(tmp)))


class RunCheckpointCallback(CheckpointCallback):
    """SB3's ``CheckpointCallback`` with atomic writes: normalization (and replay buffer)
    first, the model last, so a model file marks a complete checkpoint. Only the newest
    complete checkpoint's replay buffer is kept (they are large)."""

    def _on_step(self) -> bool:
        if self.n_calls % self.save_freq == 0:
            self.save_checkpoint()
        return True

    def save_checkpoint(self) -> None:
        """Save model, normalization and (off-policy) replay buffer at the current step."""
        vn = self.model.get_vec_normalize_env()
        if vn is not None:
            _replace(vn.save, Path(self._checkpoint_path("vecnormalize_", extension="pkl")))
        buffer = None
        if self.save_replay_buffer and getattr(self.model, "replay_buffer", None) is not None:
            buffer = Path(self._checkpoint_path("replay_buffer_", extension="pkl"))
            _replace(self.model.save_replay_buffer, buffer)
        _replace(self.model.save, Path(self._checkpoint_path(extension="zip")))
        # Only now: a kill before the model is written leaves the previous checkpoint,
        # which still needs its own replay buffer.
        if buffer is not None:
            for old in buffer.parent.glob("model_replay_buffer_*_steps.pkl"):
                if old != buffer:
                    old.unlink(missing_ok=True)


class SaveBestAgent(BaseCallback):
    """Save the agent in the safe format (and the ``VecNormalize`` pickle) beside
    ``EvalCallback``'s best model (``callback_on_new_best``)."""

    def __init__(self, best_dir: Path, export: Callable[[BaseAlgorithm, Path], Path]) -> None:
        super().__init__()
        self.best_dir, self.export = best_dir, export

    def _on_step(self) -> bool:
        vn = self.model.get_vec_normalize_env()
        if vn is not None:
            _replace(vn.save, self.best_dir / "vecnormalize.pkl")
        self.export(self.model, self.best_dir)
        return True


class WallClockLimit(BaseCallback):
    """Stop training after ``seconds`` of wall time in this process."""

    def __init__(self, seconds: float) -> None:
        super().__init__()
        self.seconds, self.start = seconds, time.monotonic()

    def _on_step(self) -> bool:
        return time.monotonic() - self.start < self.seconds


def zero_correction(model: BaseAlgorithm) -> None:
    """Zero the actor's output layer, so a new residual agent's deterministic correction
    is exactly 0 and it starts as its base policy: a random initial layer's small
    correction is a constant rate bias the base's feedback turns into a pointing error
    (measured: 0.015 deg on the paper's slew at scale 0.005, the reference's own 1e-4). The
    layer's gradients are not zero, so the correction still learns."""
    policy = model.policy
    layer = getattr(policy, "action_net", None)  # PPO, A2C
    if layer is None:
        mu = getattr(getattr(policy, "actor", None), "mu", None)  # SAC: Linear; TD3: Sequential
        linears = [m for m in mu.modules() if isinstance(m, torch.nn.Linear)] if mu else []
        layer = linears[-1] if linears else None
    if not isinstance(layer, torch.nn.Linear):
        raise ValueError(
            f"residual: cannot find the actor's output layer of {type(model).__name__}"
        )
    with torch.no_grad():
        layer.weight.zero_()
        layer.bias.zero_()
    if hasattr(policy, "actor_target"):  # off-policy: the target actor starts equal
        policy.actor_target.load_state_dict(policy.actor.state_dict())


class ActorFreeze(BaseCallback):
    """PPO fine-tuning of a cloned actor: only the critic learns until ``until_steps`` env
    steps (``requires_grad`` off for the actor's parameters and ``log_std``), so the first
    updates do not follow a random critic's advantages away from the expert. Decided by
    the model's step count, so a resumed run picks up where it was."""

    def __init__(self, until_steps: int) -> None:
        super().__init__()
        self.until_steps = until_steps

    def _set(self) -> None:
        # called after each rollout, before its update: the update after the k-th rollout
        # (k rollouts' steps done) is frozen while k rollouts are within the warm-up
        frozen = self.model.num_timesteps <= self.until_steps
        for name, p in self.model.policy.named_parameters():
            if not name.startswith(("value_net", "mlp_extractor.value_net")):
                p.requires_grad_(not frozen)

    def _on_training_start(self) -> None:
        self._set()

    def _on_rollout_end(self) -> None:
        self._set()

    def _on_step(self) -> bool:
        return True


class BCRegularizer(BaseCallback):
    """A behaviour-cloning term during PPO fine-tuning: after each rollout, ``steps``
    minibatch Adam steps on ``|a(obs) - a_expert|^2`` over the expert dataset at learning
    rate ``learning_rate * decay^k`` (``k``: rollouts so far), the observations normalized
    with the run's current statistics. Alternating with PPO's own update (DAPG's
    augmented loss, taken as a separate step) keeps SB3's PPO unchanged. The expert's
    actions are taken in the agent's units of ``action_map``."""

    def __init__(
        self, demos: Demonstrations, learning_rate: float, decay: float, steps: int,
        batch_size: int, rollout_steps: int, seed: int, action_map: ActionMap = IDENTITY,
    ) -> None:  # fmt: skip
        super().__init__()
        self.demos, self.decay, self.steps = demos, decay, steps
        self.labels = agent_labels(demos.actions, action_map)
        self.batch_size, self.learning_rate = batch_size, learning_rate
        self.rollout_steps = rollout_steps
        self.rng = np.random.default_rng(seed)
        self.optimizer: torch.optim.Optimizer | None = None

    def _on_training_start(self) -> None:
        params = [p for n, p in self.model.policy.named_parameters()
                  if not n.startswith(("value_net", "mlp_extractor.value_net", "log_std"))]  # fmt: skip
        self.optimizer = torch.optim.Adam(params, lr=self.learning_rate)

    def _on_rollout_end(self) -> None:
        k = self.model.num_timesteps // self.rollout_steps
        lr = self.learning_rate * self.decay**k
        if lr < 1e-3 * self.learning_rate or self.optimizer is None:
            return
        if not any(p.requires_grad for g in self.optimizer.param_groups for p in g["params"]):
            return  # the critic's warm-up (ActorFreeze): the actor stays as cloned
        for group in self.optimizer.param_groups:
            group["lr"] = lr
        vn = self.model.get_vec_normalize_env()
        policy = self.model.policy
        total = 0.0
        for _ in range(self.steps):
            idx = self.rng.integers(0, len(self.demos), self.batch_size)
            obs = self.demos.observations[idx]
            if vn is not None:
                obs = vn.normalize_obs(obs)
            x = torch.as_tensor(np.asarray(obs, dtype=np.float32))
            y = torch.as_tensor(self.labels[idx])
            loss = ((deterministic_action(policy, x) - y) ** 2).mean()
            self.optimizer.zero_grad()
            loss.backward()
            self.optimizer.step()
            total += float(loss.detach())
        self.logger.record("imitation/bc_learning_rate", lr)
        self.logger.record("imitation/bc_loss", total / self.steps)

    def _on_step(self) -> bool:
        return True


IMITATION_SEED_STRIDE = 100_000
"""Seeds between the expert episodes of consecutive training seeds (far more than a run's
episodes: no episode is shared)."""

DEMOS_FILE = "demonstrations.npz"
"""The expert dataset of a run that learned from an expert (:class:`Demonstrations`)."""


def _imitate(
    model: BaseAlgorithm, spec: TrainSpec, run_dir: Path, run: dict[str, Any],
    export: Callable[[BaseAlgorithm, str | Path], Path], progress: bool, seed: int,
    initialized: bool = False,
) -> Demonstrations:  # fmt: skip
    """Behaviour cloning and DAgger into ``model``'s policy before RL: the expert's
    rollouts set the observation statistics (unless the model was ``initialized`` from a
    trained agent: its own are kept), the dataset goes to ``demonstrations.npz``, the
    agent as it stands after imitation to ``imitation/`` (safe format), and each round's
    numbers to ``run.json`` (``imitation``). The expert's episodes are the run's own:
    ``imitation.seed + IMITATION_SEED_STRIDE * seed``, so training seeds learn from
    different episodes."""
    assert spec.imitation is not None
    cfg = dataclasses.replace(
        spec.imitation, seed=spec.imitation.seed + IMITATION_SEED_STRIDE * seed
    )
    tasks = expert_tasks(spec.env_id, spec.env_kwargs, cfg)
    start = time.monotonic()
    demos, stats = rollout_tasks(
        spec.env_id, tasks, cfg.episodes, cfg.seed, memory=cfg.memory, noise_std=cfg.noise_std,
        progress=progress,
    )  # fmt: skip
    if cfg.drop_failed:
        demos = clean_expert_rollouts(demos, stats)
    demos.metadata["expert"] = cfg.expert
    vn = model.get_vec_normalize_env()
    norm = None
    if vn is not None and vn.norm_obs and initialized:
        norm = ObsNormalization.from_vec_normalize(vn)
    elif vn is not None and vn.norm_obs:
        norm = normalization_of(demos.observations, model.observation_space, vn.clip_obs)
        vn.obs_rms.mean, vn.obs_rms.var = norm.mean.copy(), norm.var.copy()
        vn.obs_rms.count = norm.count
    records: list[dict[str, Any]] = [{"expert_rollout": stats.to_dict()}]

    def log(record: dict[str, Any]) -> None:
        records.append(record)
        r = record.get("rollout") or {}
        bc = record["bc"]
        print(
            f"imitation round {record['round']}: {record['samples']} samples"
            + (f", BC mse {bc['train_mse']:.3g}" if bc else "")
            + (f", rollout success {100 * r['success_rate']:.0f}%" if r else "")
        )

    demos, _ = dagger(
        model.policy, norm, spec.env_id, tasks, cfg, dataset=demos, log=log, progress=progress,
        action_map=spec.action_map,
    )  # fmt: skip
    demos.save(run_dir / DEMOS_FILE)
    export(model, run_dir / "imitation")
    run["imitation"] = {
        "expert": cfg.expert,
        "settings": {k: v for k, v in cfg.__dict__.items()},
        "dataset": DEMOS_FILE,
        "samples": len(demos),
        "wall_time_s": time.monotonic() - start,
        "rounds": records,
    }
    run["wall_time_s"] = float(run["wall_time_s"]) + run["imitation"]["wall_time_s"]
    write_json(run_dir / "run.json", run)
    return demos


def _fine_tune_callbacks(spec: TrainSpec, demos: Demonstrations, seed: int) -> list[BaseCallback]:
    """The callbacks that keep a cloned PPO agent near its expert while RL fine-tunes it."""
    cfg = spec.imitation
    assert cfg is not None
    rollout_steps = int(spec.algo_kwargs.get("n_steps", 2048)) * spec.n_envs
    out: list[BaseCallback] = [ActorFreeze(cfg.critic_warmup * rollout_steps)]
    if cfg.bc_learning_rate > 0:
        out.append(
            BCRegularizer(
                demos,
                cfg.bc_learning_rate,
                cfg.bc_decay,
                cfg.bc_steps,
                cfg.batch_size,
                rollout_steps,
                seed,
                spec.action_map,
            )  # fmt: skip
        )
    return out


_CHECKPOINT = re.compile(r"model_(\d+)_steps\.zip")


def latest_checkpoint(run_dir: Path) -> tuple[int, Path] | None:
    """``(steps, model zip)`` of the newest complete checkpoint of a run, or ``None``."""
    found = []
    for p in (run_dir / "checkpoints").glob("model_*_steps.zip"):
        m = _CHECKPOINT.fullmatch(p.name)
        if m:
            found.append((int(m.group(1)), p))
    return max(found) if found else None


def _dump_config(path: Path, env_id: str, hp: dict[str, Any]) -> None:
    with path.open("w") as fh:
        yaml.safe_dump({env_id: hp}, fh, sort_keys=False)


def evaluate_agent(
    agent_dir: str | Path, scenario: str | None, episodes: int, seed: int
) -> EvaluationResult:
    """:func:`baselines.evaluation.evaluate` of a saved agent in the env it was trained
    in (env id and kwargs), on ``scenario`` (default: its training scenario)."""
    recorded = trained_env(agent_dir)
    if recorded is None:
        raise ValueError(f"evaluate: {agent_dir} records no training env")
    env_id, env_kwargs = recorded
    kwargs = {k: v for k, v in env_kwargs.items() if k != "scenario"}
    env = acting_env(env_id, env_kwargs if scenario is None else {**kwargs, "scenario": scenario})
    policy = load_policy(agent_dir, env.config, env_id=env_id)
    return evaluate(
        policy, env.config.scenario, episodes, seed, env_kwargs=kwargs, progress=False,
        env_id=env_id, policy_name=str(agent_dir),
    )  # fmt: skip


def final_evaluation(agent_dir: str | Path, episodes: int) -> dict[str, Any]:
    """The fixed evaluation set (episode i seeded ``EVAL_SEED + i``, the training
    scenario, deterministic): its ``summary.json`` entries."""
    a = evaluate_agent(agent_dir, None, episodes, EVAL_SEED).aggregate
    return {
        "final_eval_episodes": episodes,
        "final_eval_seed": EVAL_SEED,
        "final_eval_success_rate": a["success_rate"],
        "final_eval_mean_return": a["episode_return_mean"],
        "final_eval_std_return": a["episode_return_std"],
    }


def paper_slew_check(agent_dir: str | Path) -> dict[str, Any]:
    """The agent once on the paper's slew (seed 0): final error, rate, minimum ``m`` and
    whether it meets the agents' target (success with ``m > MIN_MEASURE_TARGET``)."""
    e = evaluate_agent(agent_dir, "paper", 1, 0).episodes[0]
    return {
        "paper_final_error_deg": e["final_error_deg"],
        "paper_final_rate_deg_per_s": math.degrees(e["final_body_rate"]),
        "paper_min_singularity_measure": e["min_singularity_measure"],
        "paper_success": e["success"],
        "paper_target_met": e["success"] and e["min_singularity_measure"] > MIN_MEASURE_TARGET,
    }


def _read_run(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise FileNotFoundError(f"--resume: {path} not found (not a run?)")
    return read_json_object(path, "--resume")


def _restore(
    run_dir: Path,
    steps: int,
    zip_path: Path,
    cls: type[BaseAlgorithm],
    spec: TrainSpec,
    venv: VecEnv,
) -> BaseAlgorithm:
    """The model of a checkpoint with everything training needs to go on from it: weights
    and optimizer state (the zip), normalization statistics, and the replay buffer."""
    ckpt_dir = run_dir / "checkpoints"
    vn_path = ckpt_dir / f"model_vecnormalize_{steps}_steps.pkl"
    rb_path = ckpt_dir / f"model_replay_buffer_{steps}_steps.pkl"
    off_policy = issubclass(cls, OffPolicyAlgorithm)
    print(
        f"resume: loading {zip_path.name}"
        + (f", {vn_path.name}" if spec.normalize is not None else "")
        + (f", {rb_path.name}" if off_policy else "")
        + f" from {run_dir}: SB3 pickles, trusted as your own run's files"
    )
    if spec.normalize is not None:
        if not vn_path.is_file():
            raise ValueError(f"--resume: {vn_path} is missing (the checkpoint's statistics)")
        venv = VecNormalize.load(str(vn_path), venv)
    model = cls.load(str(zip_path), env=venv, device="cpu", tensorboard_log=str(run_dir / "tb"))
    if off_policy:
        if rb_path.is_file():
            model.load_replay_buffer(str(rb_path))
        else:
            print(f"resume: {rb_path.name} is missing; the replay buffer starts empty")
    # SB3 would reset the env in learn() with the statistics updating on the reset batch;
    # reset here with them frozen, so training goes on from the checkpoint's statistics.
    vn = model.get_vec_normalize_env()
    if vn is not None:
        was_training, vn.training = vn.training, False
    model._last_obs = model.env.reset()
    model._last_episode_starts = np.ones((model.env.num_envs,), dtype=bool)
    if vn is not None:
        vn.training = was_training
        model._last_original_obs = vn.get_original_obs()
    return model


@dataclass
class InitialAgent:
    """A trained agent a new run starts from (``--init-from``)."""

    state: dict[str, torch.Tensor]
    normalization: ObsNormalization | None
    record: dict[str, Any]
    """What ``run.json`` says of it (path, steps, hash of its weights)."""

    def apply(self, model: BaseAlgorithm) -> None:
        model.policy.load_state_dict(self.state)
        vn = model.get_vec_normalize_env()
        if vn is not None and self.normalization is not None:
            vn.obs_rms.mean = self.normalization.mean.copy()
            vn.obs_rms.var = self.normalization.var.copy()
            vn.obs_rms.count = self.normalization.count


def _initial_agent(path: Any, algo: str, spec: TrainSpec, seed: int) -> InitialAgent:
    """Read and check ``--init-from``: the agent's algo, spaces, network and normalization
    must be the new run's (a probe model of the run's spec takes its weights); every
    mismatch is a ``ValueError`` naming it."""
    agent_dir = Path(path)
    if not (agent_dir / AGENT_FILE).is_file():
        raise ValueError(f"--init-from: {agent_dir} has no agent.json (the safe agent format)")
    meta, policy, norm = read_agent(agent_dir)
    if meta.algo != algo:
        raise ValueError(f"--init-from: {agent_dir} is a {meta.algo} agent, this run trains {algo}")
    if meta.residual is not None or spec.residual is not None:
        raise ValueError("--init-from: residual agents are not supported")
    if action_map_json(meta.action_map) != action_map_json(spec.action_map):
        raise ValueError(
            f"--init-from: {agent_dir} has the action map {action_map_json(meta.action_map)}, "
            f"the config's is {action_map_json(spec.action_map)} (None: the identity)"
        )
    probe_env = make_env(spec, max(1, len(spec.tasks)), seed)  # a mixture: one env per task
    try:
        for name, ours, theirs in (
            ("observation", probe_env.observation_space, meta.observation_space),
            ("action", probe_env.action_space, meta.action_space),
        ):
            if ours.shape != theirs.shape:
                raise ValueError(
                    f"--init-from: {agent_dir} has {name}s of shape {theirs.shape}, "
                    f"{spec.env_id} has {ours.shape}"
                )
        if (norm is None) != (spec.normalize is None or not spec.normalize.get("norm_obs", True)):
            raise ValueError(
                f"--init-from: {agent_dir} {'has no' if norm is None else 'has'} observation "
                "normalization, the config's 'normalize' differs"
            )
        probe = ALGOS[algo](
            spec.policy, probe_env, seed=seed, device="cpu", verbose=0,
            **spec.algo_arguments(probe_env.action_space),
        )  # fmt: skip
        state = policy.state_dict()
        try:
            probe.policy.load_state_dict(state)
        except RuntimeError as exc:
            first = str(exc).strip().splitlines()[-1].strip()
            raise ValueError(
                f"--init-from: {agent_dir}'s network does not match the config's "
                f"policy_kwargs ({first})"
            ) from None
    finally:
        probe_env.close()
    weights = (agent_dir / WEIGHTS_FILE).read_bytes()
    return InitialAgent(
        state={k: v.detach().clone() for k, v in state.items()},
        normalization=norm,
        record={
            "path": str(agent_dir),
            "env_id": meta.env_id,
            "env_kwargs": meta.env_kwargs,
            "num_timesteps": meta.num_timesteps,
            "policy_sha256": sha256(weights),
        },
    )


def train(
    algo: str,
    config: str | os.PathLike[str] | None = None,
    timesteps: int | None = None,
    seed: int = 0,
    n_envs: int | None = None,
    out: str | os.PathLike[str] | None = None,
    resume: bool = False,
    residual: str | None = None,
    init_from: str | os.PathLike[str] | None = None,
    vec_env: str = "native",
    eval_episodes: int = 16,
    eval_every: int | None = None,
    checkpoint_every: int | None = None,
    max_minutes: float | None = None,
    progress: bool = True,
    command: str | None = None,
    callbacks: list[BaseCallback] | None = None,
) -> dict[str, Any]:
    """Train (or, with ``resume``, continue) one agent; returns the run's ``summary.json``.

    ``callbacks`` are appended to the run's own (checkpoints, evaluation, wall-clock
    limit), e.g. for a hyperparameter search. ``init_from``: an agent directory (safe
    format) whose weights and observation statistics the new run starts from.
    """
    torch.set_num_threads(1)
    began = time.monotonic()
    command = command if command is not None else shlex.join(sys.argv)
    if resume and init_from is not None:
        raise ValueError("--init-from: not with --resume (a run resumes from its own checkpoint)")
    if resume:
        if out is None:
            raise ValueError("--resume: give the run directory to continue with --out")
        run_dir = Path(out)
        run = _read_run(run_dir / "run.json")
        try:
            algo, seed, residual = run["algo"], run["seed"], run["residual"]
            n_envs, vec_env = run["n_envs"], run["vec_env"]
            eval_episodes, eval_every = run["eval_episodes"], run["eval_every"]
            checkpoint_every = run["checkpoint_every"]
        except KeyError as exc:
            raise ValueError(f"--resume: {run_dir / 'run.json'} has no {exc}") from None
        env_id, hp = read_env_config(run_dir / "config.yml")
        if run.setdefault("env_id", env_id) != env_id:
            raise ValueError(
                f"--resume: {run_dir / 'run.json'} says env id {run['env_id']!r}, "
                f"config.yml {env_id!r}"
            )
        spec = TrainSpec.from_hyperparams(algo, hp, env_id=env_id)
        if timesteps is not None:
            spec.n_timesteps = int(timesteps)
        run["commands"].append(command)
        start_from = None
    else:
        if algo not in ALGOS:
            raise ValueError(f"algo: expected one of {sorted(ALGOS)}, got {algo!r}")
        path = config if config is not None else default_config_path(algo, residual is not None)
        if not Path(path).is_file() and config is None:
            path = default_config_path(algo, False)
        env_id, hp = read_env_config(path)
        if timesteps is not None:
            hp["n_timesteps"] = int(timesteps)
        if n_envs is not None:
            hp["n_envs"] = int(n_envs)
        spec = TrainSpec.from_hyperparams(algo, hp, residual, env_id=env_id)
        if spec.residual is not None and residual is None:
            residual = spec.residual
        if residual is not None:
            wrapper = {"base": residual, "scale": spec.residual_scale}
            if spec.residual_projection != "none":
                wrapper["projection"] = spec.residual_projection
            hp["env_wrapper"] = [{RESIDUAL_WRAPPER: wrapper}]
            if not spec.action_map.is_identity and "action_map" not in hp:
                # the map came as the Zoo's wrapper: keep it in the recorded config
                hp["env_wrapper"].append({ZOO_WRAPPER: spec.action_map.to_json()})
        n_envs = spec.n_envs
        stamp = time.strftime("%Y%m%d-%H%M%S")
        name = f"{algo}{'_residual' if residual else ''}-s{seed}-{stamp}"
        run_dir = Path(out) if out is not None else Path("runs") / name
        if (run_dir / "run.json").exists():
            raise ValueError(f"--out: {run_dir} already holds a run; use --resume or a new dir")
        # checked in full before the run directory exists
        start_from = _initial_agent(init_from, algo, spec, seed) if init_from else None
        run_dir.mkdir(parents=True, exist_ok=True)
        _dump_config(run_dir / "config.yml", env_id, hp)
        eval_every = eval_every or max(spec.n_timesteps // 20, 1_000)
        checkpoint_every = checkpoint_every or max(spec.n_timesteps // 10, 1_000)
        run = {
            "algo": algo,
            "env_id": env_id,
            "seed": seed,
            "n_envs": n_envs,
            "vec_env": vec_env,
            "residual": residual,
            "residual_scale": spec.residual_scale if residual else None,
            "residual_projection": spec.residual_projection if residual else None,
            "action_map": action_map_json(spec.action_map),
            "env_kwargs": spec.env_kwargs,
            "eval_episodes": eval_episodes,
            "eval_seed": EVAL_SEED,
            "eval_every": eval_every,
            "checkpoint_every": checkpoint_every,
            "init_from": None if start_from is None else start_from.record,
            "wall_time_s": 0.0,
            "commands": [command],
        }
    write_json(run_dir / "run.json", run)
    export = model_exporter(
        algo, spec.env_id, spec.env_kwargs, residual, spec.residual_scale if residual else None,
        spec.memory, spec.action_map, spec.residual_projection if residual else None,
    )  # fmt: skip

    venv = make_env(spec, n_envs, seed, vec_env)
    eval_env = make_eval_env(spec, eval_episodes)
    cls = ALGOS[algo]
    off_policy = issubclass(cls, OffPolicyAlgorithm)
    ckpt = latest_checkpoint(run_dir) if resume else None
    if ckpt is not None:
        steps, zip_path = ckpt
        model = _restore(run_dir, steps, zip_path, cls, spec, venv)
        print(f"resuming {run_dir} from {zip_path.name} ({model.num_timesteps} steps)")
    else:
        if resume:
            print(f"resume: {run_dir} has no checkpoint yet; starting from scratch")
        if spec.normalize is not None:
            venv = VecNormalize(venv, **spec.normalize)
        model = cls(
            spec.policy,
            venv,
            seed=seed,
            device="cpu",
            verbose=0,
            tensorboard_log=str(run_dir / "tb"),
            **spec.algo_arguments(venv.action_space),
        )
        if start_from is not None:
            start_from.apply(model)
        elif residual is not None:
            zero_correction(model)
    demos = None
    if spec.imitation is not None:
        if ckpt is None:
            demos = _imitate(
                model, spec, run_dir, run, export, progress, seed, start_from is not None
            )
        else:
            demos = Demonstrations.load(run_dir / DEMOS_FILE)
    vn = model.get_vec_normalize_env()
    if spec.freeze_obs_normalization and vn is not None:  # after imitation set them
        vn.obs_rms = FrozenRunningMeanStd.of(vn.obs_rms)
    checkpoints = RunCheckpointCallback(
        save_freq=max(checkpoint_every // n_envs, 1),
        save_path=str(run_dir / "checkpoints"),
        name_prefix="model",
        save_replay_buffer=off_policy,
        save_vecnormalize=True,
    )
    run_callbacks: list[BaseCallback] = [
        checkpoints,
        EvalCallback(
            eval_env,
            n_eval_episodes=eval_episodes,
            eval_freq=max(eval_every // n_envs, 1),
            best_model_save_path=str(run_dir / "best"),
            log_path=str(run_dir / "eval"),
            deterministic=True,
            callback_on_new_best=SaveBestAgent(run_dir / "best", export),
            verbose=0,
        ),
    ]
    if demos is not None:
        run_callbacks += _fine_tune_callbacks(spec, demos, seed)
    elif spec.critic_warmup:
        rollout_steps = int(spec.algo_kwargs.get("n_steps", 2048)) * spec.n_envs
        run_callbacks.append(ActorFreeze(spec.critic_warmup * rollout_steps))
    if max_minutes is not None:
        # the limit counts the whole run, learning from an expert included
        run_callbacks.append(WallClockLimit(60.0 * max_minutes - (time.monotonic() - began)))
    run_callbacks += list(callbacks or [])
    remaining = spec.n_timesteps - model.num_timesteps
    start = time.monotonic()
    try:
        if remaining > 0:
            model.learn(
                total_timesteps=remaining,
                callback=CallbackList(run_callbacks),
                progress_bar=progress,
                reset_num_timesteps=not resume or ckpt is None,
                tb_log_name=algo.upper(),
            )
    finally:
        run["wall_time_s"] = float(run["wall_time_s"]) + time.monotonic() - start
        write_json(run_dir / "run.json", run)
    # A last checkpoint where training stopped (step or wall limit): --resume goes on from here.
    if remaining > 0:
        checkpoints.save_checkpoint()
    _replace(model.save, run_dir / "model.zip")
    vn = model.get_vec_normalize_env()
    if vn is not None:
        _replace(vn.save, run_dir / "vecnormalize.pkl")
    export(model, run_dir)
    summary = {
        "algo": algo,
        "env_id": spec.env_id,
        "residual": residual,
        "action_map": action_map_json(spec.action_map),
        "timesteps": int(model.num_timesteps),
        "target_timesteps": spec.n_timesteps,
        "n_envs": n_envs,
        "vec_env": vec_env,
        "wall_time_s": run["wall_time_s"],
        "seed": seed,
        "env_kwargs": spec.env_kwargs,
        **final_evaluation(run_dir, eval_episodes),
        **paper_slew_check(run_dir),
        "command": command,
        "commands": run["commands"],
    }
    write_json(run_dir / "summary.json", summary)
    venv.close()
    eval_env.close()
    return summary

"""Learning from the expert: expert demonstrations, behaviour cloning and DAgger.

The project ships experts that RL benchmarks rarely have: the paper's controller
(``reference``: plan + Eq. 18 tracking + Eq. 19 null motion) and the classical steering
laws, each an SB3-style ``predict``. This module turns them into training signal for an
SB3 policy:

* :func:`rollout` runs a batch of episodes of a cmg-gym env in which, each step, the
  expert labels the observed state (the action it would take) and either the expert or a
  learner acts (DAgger's mixture: the expert with probability ``beta``);
  :func:`rollout_tasks` does so over a mixture of envs;
* :class:`Demonstrations` holds the labelled transitions as plain arrays and reads and
  writes them as ``.npz`` (:data:`DATASET_FORMAT`, documented in docs/agents.md);
* :func:`behaviour_cloning` fits the deterministic action of an SB3 policy to the
  labels (Huber loss, the observations normalized by :func:`normalization_of`); a student
  that acts through an action map (:mod:`training.agents.action_map`) is fitted to the
  labels in its own units (:meth:`~training.agents.action_map.ActionMap.inverse`), the
  dataset staying in the env's;
* :func:`dagger` alternates the two: behaviour cloning on expert rollouts, then rounds in
  which the learner acts, the expert labels the states the learner visits, and the
  dataset grows (Ross, Gordon & Bagnell 2011).

The experts are classical policies on the observations (:func:`policy_labeller`) or the
privileged teacher on the episode's truth (:mod:`training.learning.privileged`);
:class:`ImitationConfig` is a training config's ``imitation`` section, which
:func:`training.learning.train.train` runs before RL.

Why written here and not taken from the ``imitation`` library (HumanCompatibleAI, whose
``algorithms/bc.py`` and ``dagger.py`` this follows: plain transition arrays, a trainer
that owns its loss, DAgger as rounds that grow one dataset): it pins gymnasium 0.29 and
SB3 2.2 and does not install beside gymnasium 1.x and SB3 2.9; and its DAgger steps one
env at a time, where our batched env and batched experts label a whole round in one pass.
"""

from __future__ import annotations

import json
import math
import time
import zipfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.policies import ActorCriticPolicy, BasePolicy
from tqdm.auto import tqdm

from baselines.policy import Policy
from cmg_gym.io import atomic_write
from training.agents.action_map import IDENTITY, ActionMap
from training.agents.format import ObsNormalization
from training.agents.memory import Memory

DATASET_FORMAT = "cmg-gym-demonstrations"
DATASET_VERSION = 1

Labeller = Callable[[np.ndarray, dict[str, Any], np.ndarray], np.ndarray]
"""``label(observations (N, k), info (batched), episode_start (N,)) -> actions (N, a)``:
what the expert would do at each observed state. The ``info`` is the env's, with
``target_quaternion`` added, so a privileged expert
(:class:`training.learning.privileged.PrivilegedRegulator`) can read the truth (the true state,
``info["task"]``) that the observations do not show."""


def policy_labeller(expert: Policy) -> Labeller:
    """The labels of a policy acting on the observations alone (any classical policy)."""

    def label(obs: np.ndarray, info: dict[str, Any], starts: np.ndarray) -> np.ndarray:
        action, _ = expert.predict(obs, episode_start=starts, deterministic=True)
        return np.asarray(action, dtype=np.float32)

    return label


# -- the dataset -------------------------------------------------------------------------


@dataclass
class Demonstrations:
    """Expert-labelled transitions, one row per visited state.

    ``observations`` (M, k) float32: what the env showed (raw, before normalization);
    ``actions`` (M, a) float32: the expert's action there, in the env's action box;
    ``episodes`` (M,) int64: the episode's reset seed; ``steps`` (M,) int32: the step
    within the episode (0 for the first observation); ``rounds`` (M,) int16: 0 for
    expert rollouts, k for the k-th DAgger round (states the learner visited).
    ``metadata``: env id, env kwargs, expert, and per round its seeds and ``beta``.
    """

    observations: np.ndarray
    actions: np.ndarray
    episodes: np.ndarray
    steps: np.ndarray
    rounds: np.ndarray
    metadata: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        m = self.observations.shape[0]
        if self.observations.ndim != 2 or self.actions.ndim != 2 or self.actions.shape[0] != m:
            raise ValueError(
                f"demonstrations: observations (M, k) and actions (M, a) must have as many rows, "
                f"got {self.observations.shape} and {self.actions.shape}"
            )
        for name in ("episodes", "steps", "rounds"):
            if getattr(self, name).shape != (m,):
                raise ValueError(
                    f"demonstrations: {name} must have shape ({m},), got {getattr(self, name).shape}"
                )

    def __len__(self) -> int:
        return int(self.observations.shape[0])

    def extend(self, other: Demonstrations) -> Demonstrations:
        """Both datasets in one (rows of ``self`` first); ``other``'s rounds are appended
        to the metadata's list."""
        if other.observations.shape[1:] != self.observations.shape[1:] or (
            other.actions.shape[1:] != self.actions.shape[1:]
        ):
            raise ValueError(
                "demonstrations: cannot join datasets of observation/action shapes "
                f"{self.observations.shape[1:]}/{self.actions.shape[1:]} and "
                f"{other.observations.shape[1:]}/{other.actions.shape[1:]}"
            )
        meta = dict(self.metadata)
        meta["rounds"] = list(self.metadata.get("rounds", [])) + list(
            other.metadata.get("rounds", [])
        )
        return Demonstrations(
            np.concatenate([self.observations, other.observations]),
            np.concatenate([self.actions, other.actions]),
            np.concatenate([self.episodes, other.episodes]),
            np.concatenate([self.steps, other.steps]),
            np.concatenate([self.rounds, other.rounds]),
            meta,
        )

    def without_episodes(self, seeds: list[int]) -> Demonstrations:
        """The dataset without the rows of the episodes reset with ``seeds``."""
        keep = ~np.isin(self.episodes, np.asarray(seeds, dtype=np.int64))
        return Demonstrations(
            self.observations[keep], self.actions[keep], self.episodes[keep],
            self.steps[keep], self.rounds[keep], dict(self.metadata),
        )  # fmt: skip

    def save(self, path: str | Path) -> Path:
        """Write ``path`` (.npz, written atomically): the arrays under their names and the
        metadata as JSON text in ``metadata``, with ``format`` and ``format_version``."""
        path = Path(path)
        meta = json.dumps(
            {"format": DATASET_FORMAT, "format_version": DATASET_VERSION, **self.metadata}
        )

        def write(tmp: Path) -> None:
            with tmp.open("wb") as fh:
                np.savez_compressed(
                    fh,
                    observations=self.observations,
                    actions=self.actions,
                    episodes=self.episodes,
                    steps=self.steps,
                    rounds=self.rounds,
                    metadata=np.array(meta),
                )

        atomic_write(path, write)
        return path

    @classmethod
    def load(cls, path: str | Path) -> Demonstrations:
        """Read a file written by :meth:`save` (no pickles: ``allow_pickle=False``);
        ``ValueError`` naming the file and what is wrong otherwise."""
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"demonstrations: no such file {path}")
        try:
            with np.load(path, allow_pickle=False) as data:
                arrays = {k: data[k] for k in data.files}
        except (ValueError, OSError, EOFError, zipfile.BadZipFile) as exc:
            raise ValueError(f"demonstrations: {path} is not a readable .npz file: {exc}") from None
        missing = [
            k
            for k in ("observations", "actions", "episodes", "steps", "rounds", "metadata")
            if k not in arrays
        ]
        if missing:
            raise ValueError(f"demonstrations: {path} has no {', '.join(missing)}")
        try:
            meta = json.loads(str(arrays["metadata"]))
        except json.JSONDecodeError as exc:
            raise ValueError(f"demonstrations: {path}: metadata is not JSON: {exc}") from None
        if not isinstance(meta, dict) or meta.get("format") != DATASET_FORMAT:
            raise ValueError(f"demonstrations: {path}: 'format' must be {DATASET_FORMAT!r}")
        if meta.get("format_version") != DATASET_VERSION:
            raise ValueError(
                f"demonstrations: {path}: format_version {meta.get('format_version')!r} is not "
                f"supported (this cmg-gym reads {DATASET_VERSION})"
            )
        meta = {k: v for k, v in meta.items() if k not in ("format", "format_version")}
        return cls(
            arrays["observations"].astype(np.float32, copy=False),
            arrays["actions"].astype(np.float32, copy=False),
            arrays["episodes"].astype(np.int64, copy=False),
            arrays["steps"].astype(np.int32, copy=False),
            arrays["rounds"].astype(np.int16, copy=False),
            meta,
        )


# -- rollouts ----------------------------------------------------------------------------


@dataclass
class RolloutStats:
    """What a rollout's episodes reached (their ends, as the env reports them)."""

    episodes: int
    success_rate: float
    final_error_deg_median: float
    final_error_deg_p95: float
    min_singularity_measure_median: float
    expert_share: float
    """Fraction of steps on which the expert's action was applied."""
    wall_time_s: float
    failed_seeds: list[int] = field(default_factory=list)
    """Reset seeds of the episodes that did not succeed."""
    final_errors: list[float] = field(default_factory=list, repr=False)
    min_measures: list[float] = field(default_factory=list, repr=False)
    successes: list[bool] = field(default_factory=list, repr=False)

    def to_dict(self) -> dict[str, Any]:
        """The summary numbers (not the per-episode lists)."""
        skip = ("final_errors", "min_measures", "successes")
        return {k: v for k, v in self.__dict__.items() if k not in skip}

    @classmethod
    def of_episodes(
        cls, final_errors: Any, min_measures: Any, successes: Any, seeds: Any,
        expert_share: float, wall_time_s: float,
    ) -> RolloutStats:  # fmt: skip
        """The stats of episodes given one value each (reset seed ``seeds[i]``)."""
        err, m = np.asarray(final_errors, float), np.asarray(min_measures, float)
        ok, seeds = np.asarray(successes, bool), np.asarray(seeds)
        return cls(
            episodes=int(err.size),
            success_rate=float(ok.mean()),
            final_error_deg_median=float(np.nanmedian(err)),
            final_error_deg_p95=float(np.nanpercentile(err, 95)),
            min_singularity_measure_median=float(np.median(m)),
            expert_share=float(expert_share),
            wall_time_s=float(wall_time_s),
            failed_seeds=[int(x) for x in seeds[~ok]],
            final_errors=err.tolist(),
            min_measures=m.tolist(),
            successes=ok.tolist(),
        )


def rollout(
    env_id: str,
    env_kwargs: dict[str, Any],
    label: Labeller,
    episodes: int,
    seed: int,
    *,
    learner: Policy | None = None,
    beta: float = 1.0,
    round_index: int = 0,
    rng: np.random.Generator | None = None,
    memory: str | None = None,
    noise_std: float = 0.0,
    progress: bool = False,
) -> tuple[Demonstrations, RolloutStats]:
    """``episodes`` episodes of ``env_id`` (episode i reset with seed ``seed + i``), all
    labelled by the expert; the applied action is the expert's with probability ``beta``
    per step (drawn from ``rng``) and the ``learner``'s otherwise (``beta = 1``: expert
    rollouts, no learner needed). Every episode runs to its end; the states after an
    episode ended are not recorded."""
    if not 0.0 <= beta <= 1.0:
        raise ValueError(f"beta: must lie in [0, 1], got {beta!r}")
    if beta < 1.0 and learner is None:
        raise ValueError("rollout: beta < 1 needs a learner")
    rng = rng if rng is not None else np.random.default_rng(seed)
    start = time.monotonic()
    env = gym.make_vec(env_id, num_envs=episodes, vectorization_mode="vector_entry_point",
                       **env_kwargs)  # fmt: skip
    try:
        obs, info = env.reset(seed=seed)
        n = episodes
        max_steps = env.unwrapped.config.max_steps
        starts = np.ones(n, dtype=bool)
        live = np.ones(n, dtype=bool)
        rows_obs, rows_act, rows_ep, rows_step = [], [], [], []
        applied_expert = 0
        applied_total = 0
        final_error = np.full(n, np.nan)
        success = np.zeros(n, dtype=bool)
        min_m = np.array(info["singularity_measure"], dtype=np.float64)
        mem = Memory(memory) if memory is not None else None
        state = mem.start(obs) if mem is not None else None
        # a privileged expert reads the truth in info; the target is part of it
        target = np.asarray(env.unwrapped.target_quaternion)
        for k in tqdm(range(max_steps), desc=f"round {round_index}", disable=not progress):
            expert_action = label(obs, {**info, "target_quaternion": target}, starts)
            idx = np.flatnonzero(live)
            if mem is not None:
                if k > 0:
                    state = mem.update(state, obs, starts)
                seen = mem.input(state)
            else:
                seen = obs
            rows_obs.append(seen[idx].copy())
            rows_act.append(expert_action[idx].astype(np.float32))
            rows_ep.append(seed + idx)
            rows_step.append(np.full(idx.size, k, dtype=np.int32))
            if beta >= 1.0:
                action = expert_action
                applied_expert += idx.size
            else:
                assert learner is not None
                mine, _ = learner.predict(seen, episode_start=starts, deterministic=True)
                use_expert = rng.random(n) < beta
                action = np.where(use_expert[:, None], expert_action, mine)
                applied_expert += int(use_expert[idx].sum())
            applied_total += idx.size
            if noise_std > 0:
                action = np.clip(action + noise_std * rng.standard_normal(action.shape), -1, 1)
            obs, _, terminated, truncated, info = env.step(np.asarray(action, dtype=np.float32))
            starts = np.zeros(n, dtype=bool)
            min_m = np.where(live, np.minimum(min_m, info["singularity_measure"]), min_m)
            ended = live & (terminated | truncated)
            if ended.any():
                final_error[ended] = info["attitude_error_deg"][ended]
                success[ended] = info["is_success"][ended]
                live &= ~ended
            if not live.any():
                break
    finally:
        env.close()
    m = sum(len(r) for r in rows_ep)
    demos = Demonstrations(
        np.concatenate(rows_obs).astype(np.float32),
        np.concatenate(rows_act),
        np.concatenate(rows_ep).astype(np.int64),
        np.concatenate(rows_step),
        np.full(m, round_index, dtype=np.int16),
        {
            "env_id": env_id,
            "env_kwargs": env_kwargs,
            "rounds": [{"round": round_index, "seed": seed, "episodes": episodes, "beta": beta}],
        },
    )
    stats = RolloutStats.of_episodes(
        final_error, min_m, success, seed + np.arange(n), applied_expert / max(applied_total, 1),
        time.monotonic() - start,
    )  # fmt: skip
    return demos, stats


Task = tuple[dict[str, Any], Labeller]
"""One env of a training mixture: its keyword arguments and the expert's labels there."""


def rollout_tasks(
    env_id: str, tasks: list[Task], episodes: int, seed: int, **kwargs: Any
) -> tuple[Demonstrations, RolloutStats]:
    """:func:`rollout` over a mixture of envs: ``episodes`` split as evenly as possible
    over ``tasks`` (the first ones take the remainder), task ``j``'s episodes seeded after
    task ``j - 1``'s, so every episode has its own seed; one dataset and the stats of all
    episodes."""
    if not tasks:
        raise ValueError("rollout: no task")
    if episodes < len(tasks):
        raise ValueError(f"rollout: {episodes} episodes cannot cover {len(tasks)} tasks")
    parts, stats, start = [], [], seed
    sizes = [episodes // len(tasks) + (j < episodes % len(tasks)) for j in range(len(tasks))]
    for (env_kwargs, label), size in zip(tasks, sizes, strict=True):
        d, st = rollout(env_id, env_kwargs, label, size, start, **kwargs)
        parts.append(d)
        stats.append(st)
        start += size
    demos = parts[0]
    for d in parts[1:]:
        demos = demos.extend(d)
    if len(tasks) > 1:
        demos.metadata["tasks"] = [kw for kw, _ in tasks]
    share = sum(s.expert_share * s.episodes for s in stats) / episodes
    seeds = [x for j, s in enumerate(stats) for x in range(sum(sizes[:j]) + seed,
                                                          sum(sizes[:j + 1]) + seed)]  # fmt: skip
    return demos, RolloutStats.of_episodes(
        [e for s in stats for e in s.final_errors], [m for s in stats for m in s.min_measures],
        [ok for s in stats for ok in s.successes], seeds, share, sum(s.wall_time_s for s in stats),
    )  # fmt: skip


# -- behaviour cloning -------------------------------------------------------------------


STD_FLOOR = 0.05
"""Smallest standard deviation :func:`normalization_of` gives a feature, as a fraction of
half its observation range."""


def normalization_of(
    observations: np.ndarray, space: Any = None, clip_obs: float = 10.0
) -> ObsNormalization:
    """The observation statistics of a dataset, in ``VecNormalize``'s form (so a run that
    normalizes observations starts from them).

    With the observation ``space`` (a bounded Box), each feature's standard deviation is
    at least :data:`STD_FLOOR` of half its range. Why: an expert varies some features
    hardly at all (the error axis of a slew about one axis, the rate about the others);
    with their own tiny variance a deviation the expert never made reads as tens of
    standard deviations, the student's input saturates, and its first mistake grows
    (measured: a cloned regulator that failed every episode succeeded in all with the
    floor)."""
    obs = np.asarray(observations, dtype=np.float64)
    var = obs.var(axis=0)
    if space is not None:
        half = (np.asarray(space.high, np.float64) - np.asarray(space.low, np.float64)) / 2
        var = np.maximum(var, np.where(np.isfinite(half), (STD_FLOOR * half) ** 2, 0.0))
    return ObsNormalization(
        mean=obs.mean(axis=0), var=var, clip_obs=float(clip_obs), epsilon=1e-8,
        count=float(obs.shape[0]),
    )  # fmt: skip


def deterministic_action(policy: BasePolicy, obs: torch.Tensor) -> torch.Tensor:
    """The action ``policy`` takes deterministically (before clipping to the box), as a
    differentiable tensor: the Gaussian mean of PPO's ``ActorCriticPolicy``."""
    if isinstance(policy, ActorCriticPolicy):
        features = policy.extract_features(obs, policy.pi_features_extractor)
        latent = policy.mlp_extractor.forward_actor(features)
        return policy.action_net(latent)
    raise ValueError(f"behaviour cloning: no deterministic action for {type(policy).__name__}")


@dataclass
class BCResult:
    """What a behaviour-cloning fit did."""

    epochs: int
    samples: int
    train_loss: float
    """Final epoch's mean Huber loss (:func:`behaviour_cloning`)."""
    train_mse: float
    """Final epoch's mean squared action error."""
    wall_time_s: float


def behaviour_cloning(
    policy: BasePolicy,
    normalization: ObsNormalization | None,
    demos: Demonstrations,
    *,
    epochs: int = 20,
    batch_size: int = 256,
    learning_rate: float = 1e-3,
    huber_delta: float = 0.01,
    seed: int = 0,
    progress: bool = False,
    action_map: ActionMap = IDENTITY,
) -> BCResult:
    """Fit ``policy``'s deterministic action to ``demos.actions`` on the (normalized)
    observations, in place: Adam on the actor's parameters, the learning rate decaying
    linearly to 0, on the Huber loss with threshold ``huber_delta`` (quadratic below it,
    linear above). Why Huber: the reference's typical actions are ~3e-3, and a few
    labels near singular states reach the rate limit (1); squared errors there would
    take the fit away from everything else. With an ``action_map`` the labels are
    ``action_map.inverse(actions)``, the policy's own units (``huber_delta`` in them too).
    Returns the final losses (in the policy's units)."""
    if epochs < 1 or batch_size < 1:
        raise ValueError("behaviour cloning: epochs and batch_size must be >= 1")
    obs = demos.observations.astype(np.float64)
    if normalization is not None:
        obs = normalization.apply(obs)
    x_all = torch.as_tensor(obs, dtype=torch.float32)
    y_all = torch.as_tensor(agent_labels(demos.actions, action_map), dtype=torch.float32)
    params = [p for name, p in policy.named_parameters() if _is_actor(name)]
    optimizer = torch.optim.Adam(params, lr=learning_rate)
    m = len(demos)
    if m == 0:
        raise ValueError("behaviour cloning: the dataset is empty")
    # linear decay to 0 over the fit: with small minibatches a constant rate leaves a noise
    # floor far above the size of the smallest actions
    total = epochs * math.ceil(m / batch_size)
    schedule = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda i: max(0.0, 1.0 - i / total))
    gen = torch.Generator().manual_seed(seed)
    start = time.monotonic()
    policy.set_training_mode(True)
    loss_sum = mse_sum = 0.0
    for _ in tqdm(range(epochs), desc="behaviour cloning", disable=not progress):
        order = torch.randperm(m, generator=gen)
        loss_sum = mse_sum = 0.0
        for lo in range(0, m, batch_size):
            idx = order[lo : lo + batch_size]
            diff = deterministic_action(policy, x_all[idx]) - y_all[idx]
            per_sample = (diff**2).mean(dim=1)
            loss = torch.nn.functional.huber_loss(diff, torch.zeros_like(diff), delta=huber_delta)
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            schedule.step()
            loss_sum += loss.item() * idx.numel()
            mse_sum += per_sample.sum().item()
    policy.set_training_mode(False)
    return BCResult(epochs, m, loss_sum / m, mse_sum / m, time.monotonic() - start)


def agent_labels(actions: np.ndarray, action_map: ActionMap = IDENTITY) -> np.ndarray:
    """An expert's env actions in the units of an agent that acts through ``action_map``
    (float32; the actions themselves for the identity)."""
    if action_map.is_identity:
        return np.asarray(actions, dtype=np.float32)
    return action_map.inverse(actions).astype(np.float32)


def _is_actor(name: str) -> bool:
    """Parameters of the actor of an ``ActorCriticPolicy`` (shared feature extractor
    included), not the critic's and not ``log_std``."""
    return not name.startswith(("value_net", "mlp_extractor.value_net", "vf_features_extractor"))


def action_error(
    policy: BasePolicy,
    normalization: ObsNormalization | None,
    demos: Demonstrations,
    action_map: ActionMap = IDENTITY,
) -> np.ndarray:
    """Per-sample mean squared error between the env action of ``policy``'s clipped
    deterministic action (through ``action_map``) and the labels (e.g. on held-out
    expert states)."""
    obs = demos.observations.astype(np.float64)
    if normalization is not None:
        obs = normalization.apply(obs)
    with torch.no_grad():
        a = deterministic_action(policy, torch.as_tensor(obs, dtype=torch.float32)).numpy()
    low, high = policy.action_space.low, policy.action_space.high
    env_action = action_map.apply(np.clip(a, low, high))
    return np.mean((env_action.astype(np.float64) - demos.actions) ** 2, axis=1)


class LearnerPolicy:
    """An SB3 policy with observation statistics as a ``Policy`` on raw observations
    (what the learner is while it is being trained: no file, no metadata), acting in the
    env's units through its ``action_map``."""

    def __init__(
        self,
        policy: BasePolicy,
        normalization: ObsNormalization | None,
        action_map: ActionMap = IDENTITY,
    ) -> None:
        self.policy = policy
        self.normalization = normalization
        self.action_map = action_map

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        obs = np.asarray(observation, dtype=np.float32)
        if self.normalization is not None:
            obs = self.normalization.apply(obs).astype(np.float32)
        action, state = self.policy.predict(obs, state, episode_start, deterministic)
        low, high = self.policy.action_space.low, self.policy.action_space.high
        return self.action_map.apply(np.clip(action, low, high)), state


# -- DAgger ------------------------------------------------------------------------------


@dataclass
class ImitationConfig:
    """The ``imitation`` section of a training config: :func:`dagger`'s settings, then
    those of the RL fine-tuning that follows (``critic_warmup``, ``bc_*``)."""

    expert: str = "reference"
    """The expert: ``reference``, any ``baselines.policies`` name, or ``privileged`` (the
    regulator built with each episode's truth, :mod:`training.learning.privileged`)."""
    episodes: int = 256
    """Episodes per round (the expert's round 0 and each DAgger round)."""
    rounds: int = 5
    """DAgger rounds after behaviour cloning on the expert's rollouts."""
    beta: float = 0.5
    """Probability that the expert acts in DAgger round 1; it decays as ``beta^k``."""
    epochs: int = 20
    """Behaviour-cloning epochs over the whole dataset after each round."""
    batch_size: int = 256
    """Minibatch size (small: the fit needs thousands of steps to resolve actions of 1e-3)."""
    learning_rate: float = 1e-3
    huber_delta: float = 0.01
    tasks: list[dict[str, Any]] = field(default_factory=list)
    """A mixture of envs to learn over: env kwargs laid over the training env's for each
    (e.g. a task feature at several sizes); episodes are split evenly among them. Empty:
    the training env alone."""
    fit: bool = True
    """Fit the policy to the labels before RL (false: only label the states an
    ``--init-from`` agent visits, for the behaviour-cloning steps during RL)."""
    drop_failed: bool = True
    """Leave the expert's failed episodes out of its rollouts (:func:`clean_expert_rollouts`)."""
    seed: int = 1_000_000
    """Seed of round 0's first episode; round k starts at ``seed + k * episodes``."""
    noise_std: float = 0.0
    """Gaussian noise (in action units) added to the applied action in every round, so the
    expert's labels show how it corrects deviations (DART: Laskey et al. 2017)."""
    memory: str | None = None
    """What the student remembers (:mod:`training.agents.memory`); set from the config's ``memory``."""
    critic_warmup: int = 4
    """RL fine-tuning: rollouts during which only the critic learns (the actor is the
    cloned one, and a random critic's advantages would undo it)."""
    bc_learning_rate: float = 0.0
    """RL fine-tuning: learning rate of the behaviour-cloning steps on the dataset after
    rollout ``k``, ``bc_learning_rate * bc_decay^k`` (0: none). They keep the learner near
    the expert where the reward gives no gradient (the singularity margin far above the
    reward's scale). A rate, not a loss weight: Adam's steps do not scale with the loss."""
    bc_decay: float = 0.99
    bc_steps: int = 8
    """Minibatch steps of the behaviour-cloning term after each rollout."""

    def __post_init__(self) -> None:
        from baselines.registry import policy_names

        experts = (*policy_names(), PRIVILEGED)  # the live registry, entries added later too
        if self.expert not in experts:
            raise ValueError(
                f"imitation.expert: expected one of {', '.join(experts)}, got {self.expert!r}"
            )
        counts = {"episodes": 1, "epochs": 1, "batch_size": 1, "bc_steps": 1, "rounds": 0,
                  "critic_warmup": 0}  # fmt: skip
        for name, low in counts.items():
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < low:
                raise ValueError(f"imitation.{name}: must be an integer >= {low}, got {v!r}")
        for name in ("beta", "bc_decay"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.0 <= v <= 1.0:
                raise ValueError(f"imitation.{name}: must lie in [0, 1], got {v!r}")
        for name in ("noise_std", "bc_learning_rate"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not v >= 0:
                raise ValueError(f"imitation.{name}: must be >= 0, got {v!r}")
        if not isinstance(self.tasks, list) or not all(isinstance(t, dict) for t in self.tasks):
            raise ValueError(
                f"imitation.tasks: expected a list of env-kwarg mappings, got {self.tasks!r}"
            )
        for name in ("learning_rate", "huber_delta"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and v > 0):
                raise ValueError(f"imitation.{name}: must be > 0, got {v!r}")

    @classmethod
    def from_dict(cls, data: Any) -> ImitationConfig:
        """From a config's ``imitation`` mapping; unknown keys are named in the error."""
        if data is None or data is True:
            return cls()
        if not isinstance(data, dict):
            raise ValueError(f"imitation: expected a mapping of settings, got {data!r}")
        known = set(cls.__dataclass_fields__) - {"memory"}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"imitation: unknown keys {unknown}; known: {sorted(known)}")
        return cls(**data)


def clean_expert_rollouts(demos: Demonstrations, stats: RolloutStats) -> Demonstrations:
    """The expert's own rollouts without its failed episodes: the reference fails about
    one random slew in a hundred (a plan through a near-singular state, or none found),
    and those episodes' labels run to the rate limit; cloning them costs more than they
    teach. DAgger's later rounds keep every label (the expert's answer at the learner's
    states, whatever the episode's end)."""
    if len(stats.failed_seeds) == stats.episodes:
        raise ValueError(
            f"imitation: the expert failed all {stats.episodes} of its episodes, nothing to "
            "clone (imitation.drop_failed: false clones them anyway)"
        )
    out = demos.without_episodes(stats.failed_seeds)
    out.metadata["dropped_failed_expert_episodes"] = list(stats.failed_seeds)
    return out


def dagger(
    policy: BasePolicy,
    normalization: ObsNormalization | None,
    env_id: str,
    tasks: list[Task],
    config: ImitationConfig,
    *,
    dataset: Demonstrations | None = None,
    log: Callable[[dict[str, Any]], None] | None = None,
    progress: bool = False,
    action_map: ActionMap = IDENTITY,
) -> tuple[Demonstrations, list[dict[str, Any]]]:
    """Behaviour cloning on the expert's rollouts over ``tasks`` (round 0, unless
    ``dataset`` is given), then ``config.rounds`` DAgger rounds; trains ``policy`` in place and returns the
    grown dataset and one record per round (rollout stats and BC losses). With
    ``config.fit`` false the policy is not fitted: the rounds only label the states it
    visits (for a behaviour-cloning term during RL on an agent that already acts).
    ``action_map``: the student's (:func:`behaviour_cloning`; it acts through it)."""
    history: list[dict[str, Any]] = []

    def fit(data: Demonstrations, seed: int) -> dict[str, Any] | None:
        if not config.fit:
            return None
        return behaviour_cloning(
            policy, normalization, data, epochs=config.epochs, batch_size=config.batch_size,
            learning_rate=config.learning_rate, huber_delta=config.huber_delta, seed=seed,
            progress=progress, action_map=action_map,
        ).__dict__  # fmt: skip

    rng = np.random.default_rng(config.seed)
    if dataset is None:
        dataset, stats = rollout_tasks(
            env_id, tasks, config.episodes, config.seed, round_index=0,
            memory=config.memory, noise_std=config.noise_std, progress=progress,
        )  # fmt: skip
        if config.drop_failed:
            dataset = clean_expert_rollouts(dataset, stats)
        dataset.metadata["expert"] = config.expert
        first = {"round": 0, "rollout": stats.to_dict()}
    else:
        first = {"round": 0, "rollout": None, "dataset": "given"}
    first.update(samples=len(dataset), bc=fit(dataset, config.seed))
    history.append(first)
    if log is not None:
        log(first)
    learner = LearnerPolicy(policy, normalization, action_map)
    for k in range(1, config.rounds + 1):
        beta = float(config.beta) ** k
        new, stats = rollout_tasks(
            env_id, tasks, config.episodes, config.seed + k * config.episodes,
            learner=learner, beta=beta, round_index=k, rng=rng, memory=config.memory,
            noise_std=config.noise_std, progress=progress,
        )  # fmt: skip
        dataset = dataset.extend(new)
        record = {"round": k, "beta": beta, "rollout": stats.to_dict(), "samples": len(dataset),
                  "bc": fit(dataset, config.seed + k)}  # fmt: skip
        history.append(record)
        if log is not None:
            log(record)
    return dataset, history


PRIVILEGED = "privileged"
"""The expert name of :class:`training.learning.privileged.PrivilegedRegulator` (reads the truth)."""


def expert_tasks(env_id: str, env_kwargs: dict[str, Any], config: ImitationConfig) -> list[Task]:
    """The training mixture of an imitation config: each of ``config.tasks`` laid over
    ``env_kwargs`` (or the env alone), with the expert built for that env (checked:
    ``ValueError`` naming a bad kwarg)."""
    from training.agents.loading import acting_env

    out = []
    for extra in config.tasks or [{}]:
        kwargs = {**env_kwargs, **extra}
        out.append((kwargs, expert_labeller(config.expert, acting_env(env_id, kwargs).config)))
    return out


def expert_labeller(name: str, config: Any) -> Labeller:
    """The labels of the expert ``name`` for an env ``config``: a classical policy
    (``reference`` or a ``baselines.policies`` name) acting on the observations, or
    :data:`PRIVILEGED`, the regulator acting on the episode's truth."""
    if name == PRIVILEGED:
        from training.learning.privileged import PrivilegedRegulator

        return PrivilegedRegulator(config)
    from training.learning.residual import make_base_policy

    return policy_labeller(make_base_policy(name, config))

"""``cmg-gym tune``: hyperparameter search with Optuna over ``cmg-gym train`` runs.

Each trial samples hyperparameters from a search space, writes them over a base config
(RL Zoo layout, default ``training/configs/<algo>.yml``) into ``<out>/trial_<n>/config.yml``
and trains it with :func:`training.learning.train.train` once per seed (``--seeds K``: seeds
``S .. S+K-1``, the same for every trial) into ``<out>/trial_<n>/seed_<s>/``. The trial's
value is the mean over its seeds of the final evaluation (the run's ``summary.json``):
``final_eval_mean_return`` (``--metric return``, default) or ``final_eval_success_rate``
(``--metric success``), maximized.

Search spaces are YAML files, ``training/configs/tune_<algo>.yml`` by default (``--space``
for another; the format is in ``tune_ppo.yml``): RL Zoo's ranges for the learning rate
(log scale), gamma, n_steps, batch_size, gae_lambda, ent_coef, clip_range and the network
width (PPO); the learning rate, batch size, tau, gamma, train_freq (gradient_steps follows
it) and the width (SAC, TD3; TD3 also the action noise). Entries the space does not name,
env kwargs included, are the base config's.

Pruning (``--pruner median``, default): every evaluation of the run's ``EvalCallback``
(each ``--eval-every`` env steps, on the fixed evaluation set) is reported to the trial,
at step ``k * T + t`` for seed index ``k`` of ``T``-step runs, so trials are compared at
the same seed and step; Optuna's median rule stops a trial whose value falls below the
median of the earlier trials at that step (not before 5 trials have finished, nor in the
first third of the first seed's run).

The study lives in a database: ``sqlite:///<out>/study.db`` by default, or any
SQLAlchemy URL (``--storage``). Running the same command again continues the study: the
trials done are kept, and ``--trials N`` is the study's total of finished (complete or
pruned) trials, so a rerun after an interruption runs only what is missing and a larger
``N`` extends the study. A trial whose process was killed stays ``running`` until its
heartbeat is ``--grace-period-s`` (default 120 s) old; the next trial started after
that marks it failed and queues it once more with the same hyperparameters. ``--max-minutes M``: no trial
starts after M minutes (the one running finishes). ``--sampler-seed S`` seeds the
sampler with S plus the number of trials the study has, so a rerun draws new points. A
study remembers the algo, base config, space, metric, steps, seeds and evaluation
episodes it was started with, and refuses to continue with others.

Several machines share one study through a database server they all reach (an SQLite
file is for one machine: network file systems do not lock it reliably). Each machine runs
the same command::

    pip install 'cmg-gym[cluster]'  # the PostgreSQL driver (psycopg 3), on every machine
    export CMG_TUNE_DB=postgresql://USER:PASSWORD@DB_HOST:5432/cmg_tune
    cmg-gym tune --algo sac --config training/configs/sac.yml --trials 64 \\
        --timesteps 200000 --seeds 2 --storage "$CMG_TUNE_DB" --study-name sac-v0 \\
        --out runs/tune-sac

The study is created by the first machine to start and loaded by the others
(``load_if_exists``). Optuna hands each machine its own trials (TPE with the constant
liar, so concurrent trials differ), and each stops once the study has 64 finished trials
(those still running elsewhere then finish too, so up to one more per other machine).
Each machine keeps the run directories of its own trials; ``best.yml`` needs only the
database. Give no ``--sampler-seed`` there, or a different one per machine: equal seeds
sample equal hyperparameters. Errors print the URL with its password hidden.

On a Ray cluster, ``--ray [ADDRESS] --workers K`` runs K such workers as Ray tasks
(:func:`tune_on_ray`, each worker :func:`tune_worker`) and summarizes the study at the
end. This is Optuna's own storage with Ray as the launcher, not Ray Tune's
``OptunaSearch``: the study stays in the database, so it can be resumed, shared with
workers outside Ray, and pruned on each evaluation as without Ray;
``--heartbeat-s`` and ``--grace-period-s`` set how soon a killed worker's trial is
failed and queued again. Each trial records the ``worker`` (``host:pid``) that ran it
in its user attributes.

Outputs in ``--out``: ``study.db`` (by default), ``trial_<n>/``, and ``best.yml``, the
best trial's config with the base config's ``n_timesteps``, ready for
``cmg-gym train --algo ALGO --config <out>/best.yml``. One line is printed per finished
trial, then a summary (best trial, its hyperparameters and value, trials by state);
``--json PATH`` writes that summary as JSON.
"""

from __future__ import annotations

import argparse
import copy
import inspect
import json
import math
import os
import shlex
import socket
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from baselines.cluster import RayTarget, add_ray_argument, ray_runner
from cmg_gym.io import jsonable, write_json, write_text

ALGO_NAMES = ("ppo", "sac", "td3")
CONFIG_DIR = Path(__file__).parent.parent / "configs"
METRICS = {"return": "final_eval_mean_return", "success": "final_eval_success_rate"}
"""``--metric`` -> the ``summary.json`` entry a trial maximizes."""
EVAL_LOG_KEYS = {"return": "eval/mean_reward", "success": "eval/success_rate"}
"""``--metric`` -> what ``EvalCallback`` logs at each intermediate evaluation."""
SAMPLERS = ("tpe", "random")
PRUNERS = ("median", "none")
STATES = ("complete", "pruned", "fail", "running", "waiting")
HEARTBEAT_S = 20
GRACE_PERIOD_S = 120
"""A running trial whose heartbeat is older than this is taken as killed (then retried once)."""
STUDY_ATTR = "cmg_gym_tune"
PARAM_KINDS = ("choices", "float", "int")
SPECIAL_PARAMS = frozenset({"net_width", "noise_std", "n_envs"})
"""Space entries that are not keyword arguments of the algorithm's class."""
SCHEDULED = ("learning_rate", "clip_range")
CAUGHT = (ValueError, RuntimeError, FloatingPointError)
"""Errors that fail one trial (e.g. a diverging network) and let the search go on."""


def default_space_path(algo: str) -> Path:
    """``training/configs/tune_<algo>.yml``."""
    return CONFIG_DIR / f"tune_{algo}.yml"


def read_space(path: str | os.PathLike[str], algo: str) -> dict[str, dict[str, Any]]:
    """The search space of a ``tune_<algo>.yml`` file: ``{hyperparameter: distribution}``,
    each distribution ``{"choices": [...]}``, ``{"float": [low, high], "log": bool}`` or
    ``{"int": [low, high], "log": bool}``. ``ValueError`` names the entry at fault."""
    from training.agents.format import ALGOS

    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"--space: no such file {p}")
    try:
        data = yaml.safe_load(p.read_text())
    except yaml.YAMLError as exc:
        raise ValueError(f"--space {p}: not valid YAML: {exc}") from None
    if not isinstance(data, dict) or list(data) != [algo]:
        keys = list(data) if isinstance(data, dict) else type(data).__name__
        raise ValueError(f"--space {p}: expected one top-level key {algo!r}, got {keys}")
    space = data[algo]
    if not isinstance(space, dict) or not space:
        raise ValueError(f"--space {p}: {algo!r} must map hyperparameter names to distributions")
    known = set(inspect.signature(ALGOS[algo].__init__).parameters) - {"self", "policy", "env"}
    known |= SPECIAL_PARAMS
    for name, dist in space.items():
        where = f"--space {p}: {name}"
        if name not in known:
            raise ValueError(
                f"{where}: not a hyperparameter of {algo} ({', '.join(sorted(known))})"
            )
        kinds = [k for k in PARAM_KINDS if isinstance(dist, dict) and k in dist]
        if len(kinds) != 1 or set(dist) - {kinds[0], "log"}:
            raise ValueError(f"{where}: expected {{choices: [...]}}, {{float: [low, high], log: "
                             f"bool}} or {{int: [low, high], log: bool}}, got {dist!r}")  # fmt: skip
        kind, arg = kinds[0], dist[kinds[0]]
        if kind == "choices":
            ok = (
                isinstance(arg, list)
                and arg
                and all(isinstance(v, (bool, int, float, str)) or v is None for v in arg)
            )
            if not ok or "log" in dist:
                raise ValueError(f"{where}: choices must be a non-empty list of numbers or strings")
            continue
        number = int if kind == "int" else (int, float)
        ok = (
            isinstance(arg, list)
            and len(arg) == 2
            and all(isinstance(v, number) and not isinstance(v, bool) for v in arg)
            and arg[0] < arg[1]
        )
        if not ok or not isinstance(dist.get("log", False), bool):
            raise ValueError(f"{where}: {kind} must be [low, high] with low < high, log a bool")
        if dist.get("log") and arg[0] <= 0:
            raise ValueError(f"{where}: a log scale needs low > 0, got {arg[0]}")
    return copy.deepcopy(space)


def sample_params(trial: Any, space: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """One value per entry of ``space`` from an Optuna trial."""
    params = {}
    for name, dist in space.items():
        log = bool(dist.get("log", False))
        if "choices" in dist:
            params[name] = trial.suggest_categorical(name, dist["choices"])
        elif "float" in dist:
            params[name] = trial.suggest_float(name, *dist["float"], log=log)
        else:
            params[name] = trial.suggest_int(name, *dist["int"], log=log)
    return params


def _python_text(value: Any) -> str:
    """``value`` as RL Zoo's ``policy_kwargs`` strings write it (what train reads back)."""
    from training.agents.format import ACTIVATIONS

    if isinstance(value, dict):
        if all(isinstance(k, str) and k.isidentifier() for k in value):
            return "dict(" + ", ".join(f"{k}={_python_text(v)}" for k, v in value.items()) + ")"
        return (
            "{" + ", ".join(f"{_python_text(k)}: {_python_text(v)}" for k, v in value.items()) + "}"
        )
    if isinstance(value, list):
        return "[" + ", ".join(_python_text(v) for v in value) + "]"
    if isinstance(value, tuple):
        return "(" + "".join(f"{_python_text(v)}, " for v in value).rstrip(" ") + ")"
    for name, cls in ACTIVATIONS.items():
        if value is cls:
            return f"nn.{name}"
    if value is None or isinstance(value, (bool, int, float, str)):
        return repr(value)
    raise ValueError(f"policy_kwargs: cannot write {value!r} into a config")


def _with_width(policy_kwargs: dict[str, Any], width: int) -> dict[str, Any]:
    """``policy_kwargs`` with every hidden layer ``width`` wide, the depth kept (2 layers
    where the config sets no ``net_arch``)."""
    kwargs = dict(policy_kwargs)
    arch = kwargs.get("net_arch", [width, width])
    if isinstance(arch, dict):
        kwargs["net_arch"] = {k: [int(width)] * len(v) for k, v in arch.items()}
    else:
        kwargs["net_arch"] = [int(width)] * len(arch)
    return kwargs


def trial_hyperparams(
    algo: str, base: dict[str, Any], params: dict[str, Any], policy_kwargs: dict[str, Any]
) -> dict[str, Any]:
    """The base config's hyperparameters with a trial's sampled ``params`` written over
    them (see the module docstring); ``policy_kwargs`` is the base's, parsed."""
    hp = copy.deepcopy(base)
    for name, value in params.items():
        if name == "net_width":
            hp["policy_kwargs"] = _python_text(_with_width(policy_kwargs, value))
        elif name in SCHEDULED and str(hp.get(name, "")).startswith("lin_"):
            hp[name] = f"lin_{value!r}"
        else:
            hp[name] = value
    if "noise_std" in params:
        hp.setdefault("noise_type", "normal")
    if algo == "ppo" and "batch_size" in hp:
        # PPO's minibatches come out of one rollout of n_steps per env.
        rollout = int(hp.get("n_steps", 2048)) * int(hp.get("n_envs", 1))
        hp["batch_size"] = min(int(hp["batch_size"]), rollout)
    if algo != "ppo" and "train_freq" in params and "gradient_steps" not in params:
        hp["gradient_steps"] = params["train_freq"]
    # The env entries last, as in the shipped configs.
    return {k: v for k, v in hp.items() if not k.startswith("env_")} | {
        k: v for k, v in hp.items() if k.startswith("env_")
    }


def trial_report_callback(trial: Any, metric: str, step_offset: int = 0) -> Any:
    """An SB3 callback for :func:`training.learning.train.train` that reports each evaluation of
    the run's ``EvalCallback`` to ``trial`` (at step ``step_offset + num_timesteps``) and
    raises ``optuna.TrialPruned`` when the study's pruner says so.

    ``EvalCallback`` records its mean reward and success rate in the model's logger and
    dumps them at once; this adds an output format to that logger that keeps them.
    """
    # SB3 is imported here, not at the top: `cmg-gym` imports every subcommand's module
    # to build its parser, and SB3 (torch) takes seconds to import.
    import optuna
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.logger import KVWriter

    key = EVAL_LOG_KEYS[metric]

    class EvalValues(KVWriter):
        def __init__(self) -> None:
            self.pending: list[tuple[int, float]] = []

        def write(self, key_values: dict[str, Any], key_excluded: Any, step: int = 0) -> None:
            if key in key_values:
                self.pending.append((int(step), float(key_values[key])))

        def close(self) -> None:
            pass

    class ReportToTrial(BaseCallback):
        def _init_callback(self) -> None:
            self.values = EvalValues()
            self.logger.output_formats.append(self.values)

        def _on_step(self) -> bool:
            while self.values.pending:
                step, value = self.values.pending.pop(0)
                trial.report(value, step_offset + step)
                if trial.should_prune():
                    self.logger.close()
                    raise optuna.TrialPruned(f"pruned at step {step} ({metric} {value:.4g})")
            return True

    return ReportToTrial()


def _hide_password(url: str) -> str:
    from sqlalchemy.engine import make_url
    from sqlalchemy.exc import ArgumentError

    try:
        return make_url(url).render_as_string(hide_password=True)
    except ArgumentError:
        return url


def open_storage(
    url: str, heartbeat_s: int = HEARTBEAT_S, grace_period_s: int = GRACE_PERIOD_S
) -> Any:
    """Optuna's database storage at ``url``: a running trial records a heartbeat every
    ``heartbeat_s``, and one whose heartbeat is ``grace_period_s`` old (its worker was
    killed) is failed and queued once more with the same hyperparameters. ``ValueError``
    if it cannot be opened (bad URL, missing driver, unreachable server)."""
    import optuna
    from sqlalchemy.exc import SQLAlchemyError

    try:
        return optuna.storages.RDBStorage(
            url,
            heartbeat_interval=heartbeat_s,
            grace_period=grace_period_s,
            heartbeat_stale_trial_callback=optuna.storages.RetryHeartbeatStaleTrialCallback(
                max_retry=1
            ),
        )
    except (SQLAlchemyError, ImportError, ValueError) as exc:
        reason = (str(exc).strip().splitlines() or [""])[0]
        hint = (
            " (install the database's driver, e.g. pip install 'cmg-gym[cluster]' (psycopg) for postgresql)"
            if isinstance(exc, ImportError)
            else ""
        )
        raise ValueError(
            f"--storage {_hide_password(url)}: cannot open the study database "
            f"({type(exc).__name__}: {reason}){hint}"
        ) from None


def _check_int(name: str, value: Any, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        raise ValueError(f"{name}: must be an integer >= {low}, got {value!r}")
    return int(value)


def _choice(name: str, value: Any, choices: Any) -> str:
    if value not in choices:
        raise ValueError(f"{name}: expected one of {', '.join(choices)}, got {value!r}")
    return value


def _settings_check(study: Any, settings: dict[str, Any], storage: str) -> None:
    """Record what the study is run with, or refuse to continue it with anything else."""
    settings = json.loads(json.dumps(jsonable(settings)))
    recorded = study.user_attrs.get(STUDY_ATTR)
    if recorded is None:
        study.set_user_attr(STUDY_ATTR, settings)
        return
    differ = sorted(k for k in set(settings) | set(recorded) if settings.get(k) != recorded.get(k))
    if differ:
        detail = "; ".join(
            f"{k}: study {recorded.get(k)!r}, now {settings.get(k)!r}" for k in differ
        )
        raise ValueError(
            f"study {study.study_name!r} in {storage} was run with other settings ({detail}); "
            "give another --study-name to start a new study"
        )


def _fmt(value: Any) -> str:
    return f"{value:.4g}" if isinstance(value, float) else str(value)


def _state(trial: Any) -> str:
    return trial.state.name.lower()


def _trial_line(study: Any, trial: Any, metric: str) -> str:
    """The progress line of a finished trial."""
    params = " ".join(f"{k}={_fmt(v)}" for k, v in trial.params.items())
    took = f" in {trial.duration.total_seconds():.0f} s" if trial.duration is not None else ""
    state = _state(trial)
    if state == "complete":
        what = f"{metric} {trial.value:.4g}"
        seeds = trial.user_attrs.get("seed_values", [])
        if len(seeds) > 1:
            what += " (seeds " + ", ".join(f"{v:.4g}" for v in seeds) + ")"
    elif state == "pruned" and trial.intermediate_values:
        step = max(trial.intermediate_values)
        what = f"pruned at step {step} ({metric} {trial.intermediate_values[step]:.4g})"
    elif state == "fail":
        what = f"failed: {trial.user_attrs.get('error', 'see the log above')}"
    else:
        what = state
    best = _best(study)
    best_text = f"; best {best.value:.4g} (trial {best.number})" if best is not None else ""
    return f"trial {trial.number}: {what}{took}{best_text} | {params}"


def _best(study: Any) -> Any:
    from optuna.trial import TrialState

    complete = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    return max(complete, key=lambda t: t.value) if complete else None


def _counts(study: Any) -> dict[str, int]:
    counts = dict.fromkeys(STATES, 0)
    for t in study.get_trials(deepcopy=False):
        counts[_state(t)] = counts.get(_state(t), 0) + 1
    return counts


@dataclass
class TrialRunner:
    """The objective of a study: train a trial's config for each seed, return the mean."""

    algo: str
    env_id: str
    base: dict[str, Any]
    space: dict[str, dict[str, Any]]
    policy_kwargs: dict[str, Any]
    out_dir: Path
    metric: str
    timesteps: int
    seeds: int
    seed: int
    eval_episodes: int
    eval_every: int | None

    def __call__(self, trial: Any) -> float:
        from training.learning.train import train

        hp = trial_hyperparams(
            self.algo, self.base, sample_params(trial, self.space), self.policy_kwargs
        )
        trial.set_user_attr("config", jsonable(hp))
        # Which machine and process ran it: trials of one study run on many.
        trial.set_user_attr("worker", f"{socket.gethostname()}:{os.getpid()}")
        trial_dir = self.out_dir / f"trial_{trial.number}"
        config = trial_dir / "config.yml"
        write_text(config, yaml.safe_dump({self.env_id: hp}, sort_keys=False))
        values: list[float] = []
        try:
            for k in range(self.seeds):
                seed, run_dir = self.seed + k, trial_dir / f"seed_{self.seed + k}"
                args = ["--algo", self.algo, "--config", str(config), "--timesteps",
                        str(self.timesteps), "--seed", str(seed), "--out", str(run_dir),
                        "--eval-episodes", str(self.eval_episodes)]  # fmt: skip
                if self.eval_every is not None:
                    args += ["--eval-every", str(self.eval_every)]
                summary = train(
                    self.algo,
                    config=config,
                    timesteps=self.timesteps,
                    seed=seed,
                    out=run_dir,
                    eval_episodes=self.eval_episodes,
                    eval_every=self.eval_every,
                    progress=False,
                    command=shlex.join(["cmg-gym", "train", *args]),
                    callbacks=[trial_report_callback(trial, self.metric, k * self.timesteps)],
                )
                value = summary[METRICS[self.metric]]
                if value is None or not math.isfinite(value):
                    raise FloatingPointError(f"seed {seed}: {METRICS[self.metric]} is {value}")
                values.append(float(value))
                trial.set_user_attr("seed_values", values)
        except CAUGHT as exc:
            trial.set_user_attr("error", f"{type(exc).__name__}: {exc}")
            raise
        return float(np.mean(values))


def open_study(
    storage: str,
    name: str,
    sampler: str = "tpe",
    pruner: str = "median",
    timesteps: int = 1,
    sampler_seed: int | None = None,
    heartbeat_s: int = HEARTBEAT_S,
    grace_period_s: int = GRACE_PERIOD_S,
) -> Any:
    """Create the study ``name`` in ``storage``, or load it if it exists (maximized).

    A ``sampler_seed`` is offset by the number of trials the study already has: a
    resumed study seeded afresh would draw the same points again."""
    import optuna

    db = open_storage(storage, heartbeat_s, grace_period_s)
    study = optuna.create_study(
        storage=db, study_name=name, direction="maximize", load_if_exists=True
    )
    seed = None if sampler_seed is None else sampler_seed + len(study.get_trials(deepcopy=False))
    samplers = {
        "tpe": lambda: optuna.samplers.TPESampler(seed=seed, constant_liar=True),
        "random": lambda: optuna.samplers.RandomSampler(seed=seed),
    }
    return optuna.load_study(
        storage=db,
        study_name=name,
        sampler=samplers[sampler](),
        pruner=(
            optuna.pruners.MedianPruner(n_startup_trials=5, n_warmup_steps=timesteps // 3)
            if pruner == "median"
            else optuna.pruners.NopPruner()
        ),
    )


def tune(
    algo: str,
    config: str | os.PathLike[str] | None = None,
    trials: int = 20,
    timesteps: int | None = None,
    storage: str | None = None,
    study_name: str | None = None,
    seeds: int = 1,
    seed: int = 0,
    max_minutes: float | None = None,
    out: str | os.PathLike[str] | None = None,
    sampler: str = "tpe",
    pruner: str = "median",
    metric: str = "return",
    space: str | os.PathLike[str] | None = None,
    eval_episodes: int = 16,
    eval_every: int | None = None,
    sampler_seed: int | None = None,
    heartbeat_s: int = HEARTBEAT_S,
    grace_period_s: int = GRACE_PERIOD_S,
    log: Callable[[str], None] = print,
    run: bool = True,
) -> dict[str, Any]:
    """Run (or continue) a search until the study has ``trials`` trials; returns the
    summary (see :func:`format_summary`) and writes ``<out>/best.yml``.

    ``config``: the base config (default ``training/configs/<algo>.yml``); ``space``:
    the search space file (default ``training/configs/tune_<algo>.yml``); ``timesteps``
    per run (default the config's ``n_timesteps``); ``storage``: a database URL (default
    ``sqlite:///<out>/study.db``); ``max_minutes``: no trial starts after this much wall
    time (the one running finishes); ``log`` gets one line per finished trial;
    ``heartbeat_s``, ``grace_period_s``: see :func:`open_storage`; ``run=False``: check
    the arguments, open (or create) the study and summarize it, running no trial. Other
    arguments: see the module docstring and ``cmg-gym tune --help``.
    """
    import optuna
    from optuna.trial import TrialState

    from training.learning.train import TrainSpec, default_config_path, read_env_config

    _choice("algo", algo, ALGO_NAMES)
    trials = _check_int("trials", trials, 1)
    seeds = _check_int("seeds", seeds, 1)
    seed = _check_int("seed", seed, 0)
    eval_episodes = _check_int("eval_episodes", eval_episodes, 1)
    if timesteps is not None:
        timesteps = _check_int("timesteps", timesteps, 1)
    if eval_every is not None:
        eval_every = _check_int("eval_every", eval_every, 1)
    if sampler_seed is not None:
        sampler_seed = _check_int("sampler_seed", sampler_seed, 0)
    heartbeat_s = _check_int("heartbeat_s", heartbeat_s, 1)
    grace_period_s = _check_int("grace_period_s", grace_period_s, 1)
    if grace_period_s <= heartbeat_s:
        raise ValueError(
            f"grace_period_s: must exceed heartbeat_s ({heartbeat_s}), got {grace_period_s}"
        )
    _choice("sampler", sampler, SAMPLERS)
    _choice("pruner", pruner, PRUNERS)
    _choice("metric", metric, tuple(METRICS))
    if max_minutes is not None and not (isinstance(max_minutes, (int, float)) and max_minutes > 0):
        raise ValueError(f"max_minutes: must be > 0, got {max_minutes!r}")
    config_path = Path(config) if config is not None else default_config_path(algo, False)
    env_id, base = read_env_config(config_path)
    spec = TrainSpec.from_hyperparams(algo, base, env_id=env_id)  # validates the base config
    search = read_space(space if space is not None else default_space_path(algo), algo)
    steps = timesteps if timesteps is not None else spec.n_timesteps
    name = study_name or f"tune-{algo}-{config_path.stem}"
    out_dir = Path(out) if out is not None else Path("runs") / name
    if storage is None:
        out_dir.mkdir(parents=True, exist_ok=True)
        storage = f"sqlite:///{out_dir.resolve() / 'study.db'}"
    shown = _hide_password(storage)
    runner = TrialRunner(
        algo=algo,
        env_id=env_id,
        base=base,
        space=search,
        policy_kwargs=spec.algo_kwargs.get("policy_kwargs") or {},
        out_dir=out_dir,
        metric=metric,
        timesteps=steps,
        seeds=seeds,
        seed=seed,
        eval_episodes=eval_episodes,
        eval_every=eval_every,
    )
    settings = {
        "algo": algo,
        "env_id": env_id,
        "base_config": base,
        "space": search,
        "metric": metric,
        "timesteps": steps,
        "seeds": seeds,
        "seed": seed,
        "eval_episodes": eval_episodes,
    }

    def report(study: optuna.Study, trial: optuna.trial.FrozenTrial) -> None:
        log(_trial_line(study, trial, metric))

    previous = optuna.logging.get_verbosity()
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    try:
        with warnings.catch_warnings():
            # Heartbeats and their stale-trial check are marked experimental (since Optuna 2.8).
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            study = open_study(
                storage, name, sampler, pruner, steps, sampler_seed, heartbeat_s, grace_period_s
            )
            _settings_check(study, settings, shown)
            if not study.get_trials(deepcopy=False) and any(out_dir.glob("trial_*")):
                raise ValueError(
                    f"--out {out_dir} holds trial directories but study {name!r} in {shown} "
                    "has no trials: give a new --out, or the --storage and --study-name of "
                    "that study"
                )
            start = time.monotonic()
            deadline = None if max_minutes is None else start + 60.0 * max_minutes
            finished = (TrialState.COMPLETE, TrialState.PRUNED)
            while run:
                optuna.storages.fail_stale_trials(study)
                if len(study.get_trials(deepcopy=False, states=finished)) >= trials:
                    break
                if deadline is not None and time.monotonic() >= deadline:
                    log(f"--max-minutes {max_minutes:g} reached: the same command continues")
                    break
                study.optimize(runner, n_trials=1, catch=CAUGHT, callbacks=[report])
            optuna.storages.fail_stale_trials(study)
            summary = _summary(study, algo, env_id, base, metric, steps, seeds, out_dir, shown)
            summary["wall_time_s"] = time.monotonic() - start
    finally:
        optuna.logging.set_verbosity(previous)
    return summary


def _summary(
    study: Any,
    algo: str,
    env_id: str,
    base: dict[str, Any],
    metric: str,
    steps: int,
    seeds: int,
    out_dir: Path,
    storage: str,
) -> dict[str, Any]:
    """The summary of a study, and its best config written to ``<out>/best.yml``."""
    best = _best(study)
    summary: dict[str, Any] = {
        "study_name": study.study_name,
        "storage": storage,
        "algo": algo,
        "env_id": env_id,
        "metric": metric,
        "objective": METRICS[metric],
        "timesteps": steps,
        "seeds": seeds,
        "out": str(out_dir),
        "trials_by_state": _counts(study),
        "trials_total": len(study.get_trials(deepcopy=False)),
        "best_trial": None,
        "best_value": None,
        "best_seed_values": None,
        "best_params": None,
        "best_config": None,
        "best_command": None,
        "trials": [
            {
                "number": t.number,
                "state": _state(t),
                "value": t.value,
                "params": t.params,
                "duration_s": None if t.duration is None else t.duration.total_seconds(),
            }
            for t in study.get_trials(deepcopy=False)
        ],
    }
    if best is None:
        return summary
    hp = dict(best.user_attrs["config"])
    hp["n_timesteps"] = base.get("n_timesteps", hp.get("n_timesteps"))
    path = out_dir / "best.yml"
    header = (
        f"# Best trial ({best.number}) of study {study.study_name!r} (cmg-gym tune --algo {algo}):\n"
        f"# {metric} {best.value:.6g}, mean over {seeds} seed(s) of {steps}-step runs.\n"
        f"# n_timesteps is the base config's. Train with:\n"
        f"#   cmg-gym train --algo {algo} --config {path}\n"
    )
    write_text(path, header + yaml.safe_dump({env_id: hp}, sort_keys=False))
    summary.update(
        best_trial=best.number,
        best_value=best.value,
        best_seed_values=best.user_attrs.get("seed_values"),
        best_params=best.params,
        best_config=str(path),
        best_command=f"cmg-gym train --algo {algo} --config {path}",
    )
    return summary


def format_summary(summary: dict[str, Any]) -> str:
    """The human summary of :func:`tune`'s result."""
    counts = summary["trials_by_state"]
    lines = [
        f"study {summary['study_name']} ({summary['storage']}): {summary['trials_total']} trials: "
        + ", ".join(f"{n} {state}" for state, n in counts.items()),
    ]
    if summary["best_trial"] is None:
        lines.append("no trial has completed yet")
        return "\n".join(lines)
    seeds = summary["best_seed_values"] or []
    lines.append(
        f"best: trial {summary['best_trial']}, {summary['metric']} {summary['best_value']:.4g} "
        f"({summary['objective']}, mean over {len(seeds)} seed(s) of {summary['timesteps']} steps)"
    )
    lines += [f"  {k}: {_fmt(v)}" for k, v in summary["best_params"].items()]
    lines.append(f"best config: {summary['best_config']}")
    lines.append(f"  {summary['best_command']}")
    return "\n".join(lines)


def register(subparsers: Any) -> None:
    """Add ``cmg-gym tune``."""
    p = subparsers.add_parser(
        "tune",
        help="hyperparameter search (Optuna) over cmg-gym train runs",
        description=(
            "Sample hyperparameters (training/configs/tune_<algo>.yml) over a base config, train "
            "each trial with cmg-gym train for --seeds seeds and maximize the mean final "
            "evaluation return (or success rate), pruning on intermediate evaluations. The "
            "study lives in --storage (default sqlite:///<out>/study.db): the same command "
            "again continues it, and machines that share a database URL and --study-name "
            "share its trials. Writes <out>/trial_<n>/ and <out>/best.yml."
        ),
    )
    p.add_argument("--algo", choices=ALGO_NAMES, required=True)
    p.add_argument(
        "--config", default=None, help="base config (default training/configs/<algo>.yml)"
    )
    p.add_argument(
        "--trials",
        type=int,
        required=True,
        help="finished trials the study should have (in total: a rerun continues)",
    )
    p.add_argument(
        "--timesteps", type=int, default=None, help="env steps per run (default the config's)"
    )
    p.add_argument(
        "--storage",
        default=None,
        metavar="URL",
        help="database URL (default sqlite:///<out>/study.db)",
    )
    p.add_argument("--study-name", default=None, help="default tune-<algo>-<config name>")
    p.add_argument(
        "--seeds", type=int, default=1, help="runs per trial, seeds --seed ... (default 1)"
    )
    p.add_argument("--seed", type=int, default=0, help="first training seed (default 0)")
    p.add_argument(
        "--max-minutes", type=float, default=None, help="start no trial after this wall time"
    )
    p.add_argument(
        "--out", default=None, help="directory of the trials (default runs/<study name>)"
    )
    p.add_argument("--sampler", choices=SAMPLERS, default="tpe")
    p.add_argument(
        "--sampler-seed", type=int, default=None, help="seed the sampler (one machine only)"
    )
    p.add_argument("--pruner", choices=PRUNERS, default="median")
    p.add_argument("--metric", choices=tuple(METRICS), default="return")
    p.add_argument(
        "--space", default=None, help="search space (default training/configs/tune_<algo>.yml)"
    )
    p.add_argument("--eval-episodes", type=int, default=16)
    p.add_argument("--eval-every", type=int, default=None, help="env steps between evaluations")
    p.add_argument(
        "--heartbeat-s", type=int, default=HEARTBEAT_S,
        help=f"a running trial's heartbeat interval (default {HEARTBEAT_S})",
    )  # fmt: skip
    p.add_argument(
        "--grace-period-s", type=int, default=GRACE_PERIOD_S,
        help=f"a trial whose heartbeat is this old is failed and run again (default "
        f"{GRACE_PERIOD_S})",
    )  # fmt: skip
    p.add_argument("--json", default=None, metavar="PATH", help="also write the summary here")
    add_ray_argument(p, "run --workers search workers on the study's database")
    p.add_argument(
        "--workers", type=int, default=None,
        help="search workers with --ray (default: one per CPU of the cluster)",
    )  # fmt: skip
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    kwargs = {
        "config": args.config,
        "trials": args.trials,
        "timesteps": args.timesteps,
        "storage": args.storage,
        "study_name": args.study_name,
        "seeds": args.seeds,
        "seed": args.seed,
        "max_minutes": args.max_minutes,
        "out": args.out,
        "sampler": args.sampler,
        "pruner": args.pruner,
        "metric": args.metric,
        "space": args.space,
        "eval_episodes": args.eval_episodes,
        "eval_every": args.eval_every,
        "sampler_seed": args.sampler_seed,
        "heartbeat_s": args.heartbeat_s,
        "grace_period_s": args.grace_period_s,
    }
    if args.ray is not None:
        summary = tune_on_ray(args.algo, args.ray, args.workers, **kwargs)
    elif args.workers is not None:
        raise ValueError("--workers: search workers run on Ray; add --ray")
    else:
        summary = tune(args.algo, log=lambda line: print(line, flush=True), **kwargs)
    print(format_summary(summary))
    if args.json:
        write_json(args.json, summary)
    return 0 if summary["best_trial"] is not None else 1


def tune_on_ray(
    algo: str, ray: bool | str, workers: int | None = None, **kwargs: Any
) -> dict[str, Any]:
    """:func:`tune` with its trials run by ``workers`` search workers on Ray
    (:func:`tune_workers`; default one per CPU of the cluster).

    The driver first opens the study (checking every argument and the study's settings,
    with no trial run), then starts the workers, each the search loop of :func:`tune`
    against the same database, and at the end summarizes the study and writes
    ``best.yml``. ``storage`` must be a database server the workers reach when ``ray``
    is a cluster address (an SQLite file is one machine's).
    """

    if workers is not None:
        workers = _check_int("workers", workers, 1)
    storage = kwargs.get("storage")
    if ray is not True and (storage is None or storage.startswith("sqlite")):
        raise ValueError(
            f"--ray {ray}: give --storage a database server every node reaches (e.g. "
            "postgresql://...): an SQLite file is one machine's"
        )
    out = kwargs.get("out")
    if out is not None:
        kwargs["out"] = str(Path(out).resolve())  # a worker's working directory is its own
    for key in ("config", "space"):
        if kwargs.get(key) is not None:
            kwargs[key] = str(Path(kwargs[key]).resolve())
    tune(algo, **kwargs, run=False)  # every check, the study created: before any worker
    _, count = tune_workers(ray, workers, {"algo": algo, **kwargs})
    summary = tune(algo, **kwargs, run=False)
    summary["workers"] = count
    return summary


# -- search workers on Ray ----------------------------------------------------------------------


def tune_worker(kwargs: dict[str, Any]) -> dict[str, Any]:
    """One search worker (the Ray task of :func:`tune_workers`): :func:`tune`
    with these arguments, its progress lines printed (Ray shows them in the driver)."""
    return tune(**kwargs, log=lambda line: print(line, flush=True))


def tune_workers(
    ray: RayTarget, workers: int | None, kwargs: dict[str, Any]
) -> tuple[list[dict[str, Any]], int]:
    """``workers`` search workers (default: one per CPU of the cluster) as Ray tasks,
    each :func:`tune_worker` with ``kwargs``; returns their summaries and the count."""
    if not ray:
        raise ValueError("--workers: search workers run on Ray; add --ray")
    with ray_runner(ray, progress=False) as run:
        count = workers if workers is not None else max(run.cluster_cpus(), 1)
        return run.map(tune_worker, [(kwargs,)] * count, desc="tune workers"), count

"""Training seeds on a Ray cluster: one ``cmg-gym train`` run per seed as a Ray task
(:mod:`baselines.cluster`); ``cmg-gym tune``'s search workers on Ray are in
:mod:`training.learning.tune`.

``cmg-gym train --seeds 0,1,2 [--ray [ADDRESS]]`` (:func:`train_seeds`) runs one
:func:`training.learning.train.train` per seed, each writing its own run directory as a single
run does: ``<out>/seed_<s>/`` with ``--out``, else ``runs/<algo>-s<seed>-<time>/`` (one
time stamp for all). A run's task takes one CPU (``train`` uses one torch thread and
the batched env steps on one core). If a worker dies, Ray runs the task again and it
continues the run from its last checkpoint (``--resume``'s path: weights, optimizer,
normalization, replay buffer), since the directory then already holds the run.

Paths (configs, ``--out``, ``--init-from``) must be readable and writable at the same
place on every node: a shared file system, or one machine.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

from baselines.cluster import RayTarget, runner


def parse_seeds(text: str) -> list[int]:
    """``"0,1,2"`` -> ``[0, 1, 2]``; ``ValueError`` naming ``--seeds`` for anything else
    (empty items, negative or repeated seeds)."""
    items = [item.strip() for item in str(text).split(",")]
    if not all(item.isdigit() for item in items):
        raise ValueError(f"--seeds: expected comma-separated integers >= 0, got {text!r}")
    seeds = [int(item) for item in items]
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"--seeds: each seed once, got {text!r}")
    return seeds


def seed_run_dirs(
    algo: str, seeds: list[int], out: str | os.PathLike[str] | None, residual: str | None
) -> dict[int, Path]:
    """Seed -> its run directory (absolute: a worker's working directory is its own)."""
    if out is not None:
        return {s: (Path(out) / f"seed_{s}").resolve() for s in seeds}
    stamp = time.strftime("%Y%m%d-%H%M%S")
    name = f"{algo}{'_residual' if residual else ''}"
    return {s: (Path("runs") / f"{name}-s{s}-{stamp}").resolve() for s in seeds}


def train_seed(kwargs: dict[str, Any], run_dir: str) -> dict[str, Any]:
    """One seed's run (the Ray task of :func:`train_seeds`): :func:`training.learning.train.train`
    into ``run_dir``. When the directory already holds the run (this task ran before and
    its worker died), the run is resumed from its last checkpoint, or started again if
    it died before its first one."""
    from training.learning.train import latest_checkpoint, train

    run = Path(run_dir)
    if not kwargs.get("resume") and (run / "run.json").is_file():
        if latest_checkpoint(run) is None:
            (run / "run.json").unlink()  # nothing to continue from: start it again
        else:
            kwargs = {k: v for k, v in kwargs.items() if k != "init_from"} | {"resume": True}
    return train(**kwargs, out=run_dir)


def train_seeds(
    algo: str,
    dirs: dict[int, Path],
    *,
    ray: RayTarget = None,
    commands: dict[int, str] | None = None,
    **train_kwargs: Any,
) -> list[dict[str, Any]]:
    """One :func:`training.learning.train.train` per seed into ``dirs[seed]`` (each with
    ``train_kwargs``; :func:`seed_run_dirs`), in this process one after the other or as
    Ray tasks; returns their summaries in the order of ``dirs``.

    ``commands``: seed -> the command recorded in its run (default: the same for all).
    Refuses, before anything runs, a run directory that already holds a run (unless
    ``resume``, which continues each seed's run instead)."""
    if not dirs:
        raise ValueError("--seeds: no seed given")
    resume = bool(train_kwargs.get("resume"))
    for seed, run_dir in dirs.items():
        held = (run_dir / "run.json").is_file()
        if held and not resume:
            raise ValueError(f"--out: {run_dir} already holds a run; use --resume or a new dir")
        if resume and not held:
            raise ValueError(f"--resume: {run_dir} holds no run (seed {seed})")
    # Absolute paths: a Ray worker does not run in this process's working directory.
    for key in ("config", "init_from"):
        if train_kwargs.get(key) is not None:
            train_kwargs[key] = str(Path(train_kwargs[key]).resolve())
    tasks = []
    for seed, run_dir in dirs.items():
        kwargs = {**train_kwargs, "algo": algo, "seed": seed}
        if commands is not None:
            kwargs["command"] = commands[seed]
        if ray:
            kwargs["progress"] = False  # a worker's bars would interleave in the driver's log
        tasks.append((kwargs, str(run_dir)))
    with runner(ray, progress=False) as run:
        return run.map(train_seed, tasks, desc="train")

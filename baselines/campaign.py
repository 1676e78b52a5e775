"""Monte Carlo campaigns: one evaluation split into episode chunks, run anywhere.

An evaluation of ``episodes`` episodes from ``seed`` (episode ``i`` seeded ``seed + i``,
:func:`baselines.evaluation.evaluate`) is split into chunks of ``chunk_episodes``
consecutive episodes: chunk ``k`` holds episodes ``[k c, min((k + 1) c, episodes))``
with their own seeds and reset options. Each chunk is evaluated as one batch by a
fresh policy, in this process or as a Ray task (:mod:`baselines.cluster`), and the
chunks are put back together in episode order (:func:`merge`).

Why chunks are part of the campaign's definition: the classical policies act on each
episode of a batch independently, but a learned policy's actions depend in their last
bits on how many observations its network sees at once (torch's matrix products pick
their kernels by batch size), and in a closed loop the last bits can decide an outcome
(measured: every shipped agent ends the same 8 episodes at other final errors when they
are batched as 3 + 1 + 4; for ``ppo_v1_s0`` one of 7 paper slews succeeded in one batching
only; on other CPUs the two can agree). So the chunk boundaries depend only on
``episodes`` and ``chunk_episodes``, never on the number of workers, and a run without
Ray evaluates the same chunks one after the other: the same ``chunk_episodes`` gives
the same numbers, bit for bit, with or without a cluster. With ``episodes <=
chunk_episodes`` (the default commands) a campaign is one plain ``evaluate``. Every
chunk runs with one BLAS thread (:func:`one_blas_thread`).
"""

from __future__ import annotations

import argparse
import contextlib
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

from baselines.cluster import LocalRunner, Runner
from baselines.evaluation import EvaluationResult, aggregate, evaluate
from baselines.policy import Policy

DEFAULT_CHUNK_EPISODES = 100
"""Episodes per chunk: large enough that the batched env and a network's forward pass
run at full speed, small enough that a 10,000-episode level spreads over 100 tasks."""


@contextlib.contextmanager
def one_blas_thread() -> Iterator[None]:
    """BLAS and LAPACK (OpenBLAS under numpy and scipy) on one thread for the block.

    Every chunk runs so, wherever it runs: the re-planning reference's SLSQP solves end in
    other last bits on 2 BLAS threads than on 1 (measured: a 90 deg yaw-offset level's
    median final error 5.8956e-05 against 5.8959e-05 deg), and a Ray worker has one
    thread (Ray sets ``OMP_NUM_THREADS=1``). So the numbers depend neither on where a
    chunk ran nor on the core count of the machine.
    """
    with threadpool_limits(limits=1, user_api="blas"):
        yield


def check_chunk_episodes(chunk_episodes: Any) -> int:
    """``chunk_episodes`` as an int >= 1, or ``ValueError`` naming it."""
    if (
        isinstance(chunk_episodes, bool)
        or not isinstance(chunk_episodes, (int, np.integer))
        or chunk_episodes < 1
    ):
        raise ValueError(f"chunk_episodes: must be an integer >= 1, got {chunk_episodes!r}")
    return int(chunk_episodes)


def add_chunk_argument(parser: argparse.ArgumentParser) -> None:
    """``--chunk-episodes N`` (``args.chunk_episodes``)."""
    parser.add_argument(
        "--chunk-episodes",
        type=int,
        default=DEFAULT_CHUNK_EPISODES,
        metavar="N",
        help=f"episodes per task (default {DEFAULT_CHUNK_EPISODES}); part of what defines "
        "an agent's numbers (its network's results depend on the batch), with or without --ray",
    )


def chunks(episodes: int, chunk_episodes: int = DEFAULT_CHUNK_EPISODES) -> list[tuple[int, int]]:
    """``[(start, stop), ...]``: episodes ``start .. stop - 1`` of each chunk, in order."""
    size = check_chunk_episodes(chunk_episodes)
    return [(start, min(start + size, episodes)) for start in range(0, episodes, size)]


def evaluate_chunk(
    make_policy: Callable[[], Policy],
    scenario: str,
    seed: int,
    start: int,
    stop: int,
    env_kwargs: dict[str, Any] | None = None,
    options: list[dict[str, Any]] | None = None,
    policy_name: str | None = None,
    env_id: str = "CMGSlew-v0",
    deterministic: bool = True,
    record: bool = False,
) -> EvaluationResult:
    """Episodes ``start .. stop - 1`` of the campaign from ``seed``, by a new policy.

    ``options``: this chunk's reset options, one dict per episode. A Ray task of
    :func:`evaluate_campaign` (a module-level function, so a worker imports it instead
    of unpickling code).
    """
    with one_blas_thread():
        return evaluate(
            make_policy(),
            scenario,
            stop - start,
            seed + start,
            env_kwargs=env_kwargs,
            progress=False,
            record=record,
            options=options,
            deterministic=deterministic,
            policy_name=policy_name,
            env_id=env_id,
        )


def merge(parts: list[EvaluationResult], seed: int) -> EvaluationResult:
    """The chunks of one campaign (in episode order) as one result from ``seed``: the
    episodes concatenated, the aggregate over all of them."""
    if not parts:
        raise ValueError("merge: no chunks")
    episodes = [e for p in parts for e in p.episodes]
    recorded = all(p.trajectories is not None for p in parts)
    return EvaluationResult(
        policy=parts[0].policy,
        scenario=parts[0].scenario,
        seed=int(seed),
        episodes=episodes,
        aggregate=aggregate(episodes),
        trajectories=[t for p in parts for t in p.trajectories or ()] if recorded else None,
        env_kwargs=parts[0].env_kwargs,
        env_id=parts[0].env_id,
    )


def evaluate_campaign(
    make_policy: Callable[[], Policy],
    scenario: str,
    episodes: int,
    seed: int,
    *,
    chunk_episodes: int = DEFAULT_CHUNK_EPISODES,
    runner: Runner | None = None,
    env_kwargs: dict[str, Any] | None = None,
    options: list[dict[str, Any]] | None = None,
    policy_name: str | None = None,
    env_id: str = "CMGSlew-v0",
    deterministic: bool = True,
    record: bool = False,
) -> EvaluationResult:
    """:func:`~baselines.evaluation.evaluate` in chunks, each chunk a task of ``runner``
    (default: this process). ``make_policy()`` builds the policy for a chunk, in the
    process that runs it: it must be picklable for Ray (a module-level function or a
    ``functools.partial`` of one). Same arguments -> the same result, whatever runs it."""
    if isinstance(episodes, bool) or not isinstance(episodes, (int, np.integer)) or episodes < 1:
        raise ValueError(f"episodes: must be an integer >= 1, got {episodes!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed: must be an integer >= 0, got {seed!r}")
    if options is not None and len(options) != episodes:
        raise ValueError(f"options: expected one dict per episode ({episodes}), got {len(options)}")
    tasks = [
        (make_policy, scenario, int(seed), start, stop, env_kwargs,
         None if options is None else options[start:stop], policy_name, env_id,
         deterministic, record)
        for start, stop in chunks(int(episodes), chunk_episodes)
    ]  # fmt: skip
    parts = (runner or LocalRunner(progress=False)).map(
        evaluate_chunk, tasks, desc=f"{policy_name or 'policy'} on {scenario}"
    )
    return merge(parts, int(seed))

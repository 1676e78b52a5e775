"""Where a command's tasks run: in this process, or as Ray tasks on a cluster.

Commands that split their work into independent tasks (``cmg-gym evaluate`` and
``cmg-gym benchmark`` into episode chunks, ``cmg-gym train --seeds`` into one run per
seed, ``cmg-gym tune --workers`` into search workers) hand them to a :class:`Runner`:
:class:`LocalRunner` runs them one after the other, :class:`RayRunner` as Ray tasks
(``@ray.remote`` functions over plain data), handing each result back with its task's
index, so the commands assemble them in submission order and a result never depends
on which worker ran a task or when it finished. A task whose worker dies (a killed
process, a lost node) is run again by Ray, up to :data:`TASK_RETRIES` times; an
exception raised by the task itself is not retried (the commands record those as
results).

Ray is optional (the ``cluster`` extra) and imported only when a command is given
``--ray``: without it every command runs in this process as before, and ``--ray``
fails with a one-line hint naming the extra.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import socket
from collections.abc import Callable, Iterator, Sequence
from typing import Any, Protocol

from tqdm.auto import tqdm

INSTALL_HINT = "pip install 'cmg-gym[cluster]'"
TASK_RETRIES = 3
"""How many times Ray runs a task again after its worker died."""

RayTarget = bool | str | None
"""``None``/``False``: this process; ``True``: a new local Ray instance; a string: the
address of a running Ray cluster (``"auto"``, ``"HOST:6379"``)."""


class Runner(Protocol):
    """Runs ``fn(*args)`` for each tuple of ``tasks``."""

    def imap(
        self, fn: Callable[..., Any], tasks: Sequence[tuple[Any, ...]], *, desc: str = "tasks"
    ) -> Iterator[tuple[int, Any]]:
        """``(index of the task, its result)`` as each task finishes."""
        ...

    def map(
        self, fn: Callable[..., Any], tasks: Sequence[tuple[Any, ...]], *, desc: str = "tasks"
    ) -> list[Any]:
        """Every result, in the order of ``tasks``."""
        ...


def _in_order(pairs: Iterator[tuple[int, Any]], count: int) -> list[Any]:
    results: list[Any] = [None] * count
    for i, result in pairs:
        results[i] = result
    return results


def add_ray_argument(parser: argparse.ArgumentParser, what: str) -> None:
    """``--ray [ADDRESS]`` (``args.ray``: ``None``, ``True`` or the address)."""
    parser.add_argument(
        "--ray",
        nargs="?",
        const=True,
        default=None,
        metavar="ADDRESS",
        help=f"{what} as Ray tasks: on a new local Ray instance, or on the running "
        f"cluster at ADDRESS (auto, HOST:6379); needs the cluster extra ({INSTALL_HINT})",
    )


def require_ray() -> Any:
    """The ``ray`` module, or ``ValueError`` with the install hint (a one-line CLI error)."""
    try:
        import ray
    except ImportError:
        raise ValueError(f"--ray: Ray is not installed; {INSTALL_HINT}") from None
    return ray


class LocalRunner:
    """Every task in this process, one after the other (the commands without ``--ray``)."""

    def __init__(self, progress: bool = True) -> None:
        self.progress = progress

    def imap(
        self, fn: Callable[..., Any], tasks: Sequence[tuple[Any, ...]], *, desc: str = "tasks"
    ) -> Iterator[tuple[int, Any]]:
        for i, args in enumerate(tqdm(tasks, desc=desc, unit="task", disable=not self.progress)):
            yield i, fn(*args)

    def map(
        self, fn: Callable[..., Any], tasks: Sequence[tuple[Any, ...]], *, desc: str = "tasks"
    ) -> list[Any]:
        return _in_order(self.imap(fn, tasks, desc=desc), len(tasks))


class RayRunner:
    """Every task as a Ray task of ``num_cpus`` CPUs.

    Ray decides where each runs (one task per free CPU, on any node). At most
    :attr:`in_flight` tasks are submitted and not yet collected at a time (four per CPU
    of the cluster), Ray's pattern for limiting pending tasks, so a campaign of 100,000
    chunks holds neither 100,000 task specs nor all their results in the driver.
    """

    def __init__(self, num_cpus: float = 1, progress: bool = True) -> None:
        self.ray = require_ray()
        self.num_cpus = num_cpus
        self.progress = progress
        self.in_flight = max(4 * self.cluster_cpus(), 8)

    def imap(
        self, fn: Callable[..., Any], tasks: Sequence[tuple[Any, ...]], *, desc: str = "tasks"
    ) -> Iterator[tuple[int, Any]]:
        ray = self.ray
        remote = ray.remote(num_cpus=self.num_cpus, max_retries=TASK_RETRIES)(fn)
        index: dict[Any, int] = {}
        submitted = 0
        with tqdm(total=len(tasks), desc=desc, unit="task", disable=not self.progress) as bar:
            while submitted < len(tasks) or index:
                while submitted < len(tasks) and len(index) < self.in_flight:
                    index[remote.remote(*tasks[submitted])] = submitted
                    submitted += 1
                done, _ = ray.wait(list(index), num_returns=1)
                for ref in done:
                    yield index.pop(ref), ray.get(ref)
                    bar.update(1)

    def map(
        self, fn: Callable[..., Any], tasks: Sequence[tuple[Any, ...]], *, desc: str = "tasks"
    ) -> list[Any]:
        return _in_order(self.imap(fn, tasks, desc=desc), len(tasks))

    def cluster_cpus(self) -> int:
        """The CPUs of the cluster (all nodes)."""
        return int(self.ray.cluster_resources().get("CPU", 0))


def _check_reachable(address: str) -> None:
    """``ValueError`` if ``HOST:PORT`` accepts no connection: Ray itself would retry an
    unreachable head for minutes before it gives up."""
    host, sep, port = address.rpartition(":")
    if not sep or not port.isdigit() or not host or "://" in address:
        return  # "local", "auto" and other forms: Ray's own checks
    try:
        socket.create_connection((host, int(port)), timeout=10).close()
    except OSError as exc:
        raise ValueError(f"--ray {address}: no Ray head reachable there ({exc})") from None


@contextlib.contextmanager
def runner(
    ray: RayTarget = None, *, progress: bool = True, num_cpus: float = 1
) -> Iterator[Runner]:
    """A :class:`LocalRunner` for ``ray`` ``None``/``False``, else :func:`ray_runner`."""
    if ray is None or ray is False:
        yield LocalRunner(progress)
        return
    with ray_runner(ray, progress=progress, num_cpus=num_cpus) as run:
        yield run


@contextlib.contextmanager
def ray_runner(
    ray: bool | str = True, *, progress: bool = True, num_cpus: float = 1
) -> Iterator[RayRunner]:
    """A :class:`RayRunner` connected to ``ray`` for the block.

    ``ray=True`` starts a local Ray instance (with all the CPUs of the machine it runs on) and stops it
    at the end; an address connects to that running cluster (``ray start --head`` on its
    head node) and disconnects at the end. When this process is already connected
    (``ray.init`` was called), that connection is used and left open.
    """
    if ray is not True and (not isinstance(ray, str) or not ray.strip()):
        raise ValueError(f"--ray: expected nothing or a cluster address, got {ray!r}")
    mod = require_ray()
    # "local": a new instance even where `ray start` runs one (ray.init() would join it).
    address = "local" if ray is True else ray.strip()
    _check_reachable(address)
    if mod.is_initialized():
        yield RayRunner(num_cpus, progress)
        return
    # A local instance without the dashboard: it needs ray[default], which the extra skips.
    local = {"include_dashboard": False} if address == "local" else {}
    try:
        mod.init(address=address, logging_level=logging.WARNING, **local)
    except (ConnectionError, RuntimeError) as exc:
        reason = (str(exc).strip().splitlines() or [""])[0]
        raise ValueError(f"--ray {ray}: cannot connect to a Ray cluster ({reason})") from None
    try:
        yield RayRunner(num_cpus, progress)
    finally:
        mod.shutdown()

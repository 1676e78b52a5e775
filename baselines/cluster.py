"""Where a command's tasks run: in this process, or as Ray tasks on a cluster.

Commands that split their work into independent tasks (``cmg-gym evaluate`` and
``cmg-gym benchmark`` into episode chunks, ``cmg-gym train --seeds`` into one run per
seed, ``cmg-gym tune --workers`` into search workers) hand them to a :class:`Runner`:
:class:`LocalRunner` runs them one after the other, :class:`RayRunner` submits them all
as Ray tasks (``@ray.remote`` functions over plain data) and returns the results in
submission order (``ray.get`` on the list), so a result never depends on which worker
ran a task or when it finished. A task whose worker dies (a killed process, a lost
node) is run again by Ray, up to :data:`TASK_RETRIES` times; an exception raised by the
task itself is not retried (the commands record those as results).

Ray is optional (the ``cluster`` extra) and imported only when a command is given
``--ray``: without it every command runs in this process as before, and ``--ray``
fails with a one-line hint naming the extra.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
from collections.abc import Callable, Iterator, Sequence
from typing import Any, Protocol

from tqdm.auto import tqdm

INSTALL_HINT = "pip install 'cmg-gym[cluster]'"
TASK_RETRIES = 3
"""How many times Ray runs a task again after its worker died."""

RayTarget = bool | str | None
"""``None``/``False``: this process; ``True``: a new local Ray instance; a string: the
address of a running Ray cluster (``"auto"``, ``"HOST:6379"``, ``"ray://HOST:10001"``)."""


class Runner(Protocol):
    """Runs ``fn(*args)`` for each tuple of ``tasks`` and returns the results in order."""

    def map(
        self,
        fn: Callable[..., Any],
        tasks: Sequence[tuple[Any, ...]],
        *,
        desc: str = "tasks",
        on_result: Callable[[int, Any], None] | None = None,
    ) -> list[Any]: ...


def add_ray_argument(parser: argparse.ArgumentParser, what: str) -> None:
    """``--ray [ADDRESS]`` (``args.ray``: ``None``, ``True`` or the address)."""
    parser.add_argument(
        "--ray",
        nargs="?",
        const=True,
        default=None,
        metavar="ADDRESS",
        help=f"run {what} as Ray tasks: on a new local Ray instance, or on the running "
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

    def map(
        self,
        fn: Callable[..., Any],
        tasks: Sequence[tuple[Any, ...]],
        *,
        desc: str = "tasks",
        on_result: Callable[[int, Any], None] | None = None,
    ) -> list[Any]:
        results = []
        for i, args in enumerate(tqdm(tasks, desc=desc, unit="task", disable=not self.progress)):
            results.append(fn(*args))
            if on_result is not None:
                on_result(i, results[-1])
        return results


class RayRunner:
    """Every task as a Ray task of ``num_cpus`` CPUs, all submitted at once.

    Ray decides where each runs (one task per free CPU, on any node); the results come
    back in submission order whatever the finish order. ``on_result(i, result)`` is
    called in the driver as each task finishes (in finish order), e.g. to store it.
    """

    def __init__(self, num_cpus: float = 1, progress: bool = True) -> None:
        self.ray = require_ray()
        self.num_cpus = num_cpus
        self.progress = progress

    def map(
        self,
        fn: Callable[..., Any],
        tasks: Sequence[tuple[Any, ...]],
        *,
        desc: str = "tasks",
        on_result: Callable[[int, Any], None] | None = None,
    ) -> list[Any]:
        ray = self.ray
        remote = ray.remote(num_cpus=self.num_cpus, max_retries=TASK_RETRIES)(fn)
        refs = [remote.remote(*args) for args in tasks]
        index = {ref: i for i, ref in enumerate(refs)}
        pending = list(refs)
        with tqdm(total=len(refs), desc=desc, unit="task", disable=not self.progress) as bar:
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                for ref in done:
                    if on_result is not None:
                        on_result(index[ref], ray.get(ref))
                    bar.update(1)
        return ray.get(refs)

    def cluster_cpus(self) -> int:
        """The CPUs of the cluster (all nodes)."""
        return int(self.ray.cluster_resources().get("CPU", 0))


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

    ``ray=True`` starts a local Ray instance (with all this machine's CPUs) and stops it
    at the end; an address connects to that running cluster (``ray start --head`` on its
    head node) and disconnects at the end. When this process is already connected
    (``ray.init`` was called), that connection is used and left open.
    """
    if ray is not True and (not isinstance(ray, str) or not ray.strip()):
        raise ValueError(f"--ray: expected nothing or a cluster address, got {ray!r}")
    mod = require_ray()
    if mod.is_initialized():
        yield RayRunner(num_cpus, progress)
        return
    # "local": a new instance even where `ray start` runs one (ray.init() would join it).
    address = "local" if ray is True else ray.strip()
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

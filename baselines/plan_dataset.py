"""A dataset of the paper optimizer's plans (Eqs. 5-8) for slews drawn as the scenarios draw them.

Slew ``i`` of a campaign from ``seed`` is drawn from ``numpy.random.default_rng(seed + i)``
(the generator ``env.reset(seed=seed + i)`` hands its scenario) by the ``paper_yaw_offset``
sampler when ``i % yaw_every == yaw_every - 1`` and by the ``random`` sampler otherwise
(:mod:`cmg_gym.scenarios`). Both start at rest with zero CMG momentum, so the total momentum
is zero and the problem is invariant to a common rotation of the inertial frame: it is posed
in the target frame, from ``q0 = conj(q_target) (x) q`` to the identity, over ``duration``
(150 s, the reference's maneuver time), on ``steps`` RK4 steps (100, the reference's
re-planning grid), degree 4, gimbals returning to their start.

Labels made consistent. The multi-start optimizer picks the best of several local optima,
and which one wins can jump between neighbouring slews, which no smooth model can follow.
Each label is instead the local optimum reached by **continuation in the slew angle**: the
slew of angle ``phi`` about axis ``a`` is embedded in the family ``q0(s)`` of angle ``s phi``
about the same axis, with the same gimbal start; at ``s = 0`` the plan ``x = 0`` (gimbals at
rest) is exact, and SLSQP is run at ``s = 1/n, 2/n, ..., 1`` (``n = ceil(phi /
continuation_deg)``), each from the previous solution (coarse phase of
:func:`baselines.open_loop.multistart`, the last one refined on the problem's grid by
:func:`baselines.open_loop.optimize` with no random start). The label is thus the branch
of optima that grows continuously out of "no slew, no gimbal motion", a function of the
boundary conditions alone (not of other slews, the chunking or the worker), and smooth
wherever that branch does not fold. For comparison, each ``reference_every``-th slew is
also solved as ``ReferencePolicy`` plans an episode (``optimize(starts=reference_starts,
refine=1, seed=0)``); its min m and time are stored beside the label's.

Campaign. Slews are solved in chunks of ``chunk`` consecutive indices, each chunk a task of
:mod:`baselines.cluster` (this process, or Ray with ``--ray``) on one BLAS thread; each slew
depends only on its seed and the settings, so the arrays are bit-identical either way (the
wall times are measurements and differ). Each chunk is written atomically to
``OUT/chunks/``; ``--resume`` keeps the chunks already there (refusing ones of other
settings), so a run stopped by ``--max-minutes`` or a kill continues where it was, and a
larger ``--slews`` extends a dataset. The chunks done are merged into ``OUT/plans.npz``::

    python -m baselines.plan_dataset --slews 3000 --seed 0 --out runs/plans --chunk 50 \\
        --max-minutes 60 --resume [--ray]

Format (``plans.npz``, numpy arrays only, read with ``allow_pickle=False``; ``n`` slews):

========================= =============== ===================================================
key                       shape, dtype    what
========================= =============== ===================================================
``seed``                  (n,) int64      the slew's generator seed
``scenario``              (n,) int8       index into ``meta["scenarios"]``
``initial_attitude``      (n, 4) float64  ``q0``, body relative to the target frame, scalar >= 0
``gimbal_angles``         (n, 4) float64  start gimbal angles (rad)
``duration``              (n,) float64    maneuver time T (s)
``inputs``                (n, 11) float64 :func:`slew_features`: rotation vector of ``q0`` (rad,
                                          body frame), ``sin`` and ``cos`` of the gimbal angles
``parameters``            (n, 8) float64  the label's free parameters (the optimizer's scaled
                                          basis, :func:`baselines.open_loop.plan_parameters`);
                                          NaN where ``status >= 2``
``coefficients``          (n, 4, 4)       the label's Eq. (6) coefficients ``(N, 4)``; NaN likewise
``min_measure``           (n,) float64    the label's min m on the problem's grid (NaN likewise)
``status``                (n,) int8       0 converged; 1 feasible, SLSQP not converged
                                          (iteration limit); 2 no feasible plan; 3 solver error
``solve_time``            (n,) float64    the label's wall time (s)
``reference_min_measure`` (n,) float64    the reference planner's min m (NaN: not run or failed)
``reference_parameters``  (n, 8) float64  its free parameters (NaN likewise)
``reference_status``      (n,) int8       -1 not run; else as ``status``
``reference_time``        (n,) float64    its wall time (s; NaN: not run)
``meta``                  () str          JSON: format, version, settings, scenarios, input
                                          names, and ``digest``
========================= =============== ===================================================

``digest`` is the SHA-256 of every array but the wall times and ``meta`` (keys sorted,
little-endian bytes): the same settings and slews give the same digest on any machine
and runner, and :func:`load_plans` refuses a file whose arrays no longer match it (as
it refuses a truncated or otherwise unreadable file), with one line naming the file.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import math
import os
import sys
import time
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from baselines.open_loop import OpenLoopProblem, multistart, optimize, plan_parameters
from cmg_gym import physics
from cmg_gym.params import CMGCluster
from cmg_gym.scenarios import SCENARIOS, ScenarioSettings

FORMAT = "cmg-gym plan dataset"
FORMAT_VERSION = 1
SCENARIO_NAMES = ("random", "paper_yaw_offset")
INPUT_NAMES = (
    "rotvec_x", "rotvec_y", "rotvec_z",
    "sin_sigma1", "sin_sigma2", "sin_sigma3", "sin_sigma4",
    "cos_sigma1", "cos_sigma2", "cos_sigma3", "cos_sigma4",
)  # fmt: skip
"""The model's inputs, :func:`slew_features`'s columns."""

STATUS_CONVERGED, STATUS_NOT_CONVERGED, STATUS_INFEASIBLE, STATUS_ERROR = 0, 1, 2, 3
_TIMING_KEYS = ("solve_time", "reference_time")
_KEYS = (
    "seed", "scenario", "initial_attitude", "gimbal_angles", "duration", "inputs",
    "parameters", "coefficients", "min_measure", "status", "solve_time",
    "reference_min_measure", "reference_parameters", "reference_status", "reference_time",
)  # fmt: skip


@dataclass(frozen=True)
class PlanSettings:
    """How every slew of a dataset is drawn and solved (see the module docstring)."""

    seed: int = 0
    yaw_every: int = 10
    duration: float = 150.0
    steps: int = 100
    degree: int = 4
    continuation_deg: float = 30.0
    reference_starts: int = 4
    reference_every: int = 1

    def __post_init__(self) -> None:
        for name, low in (("seed", 0), ("yaw_every", 1), ("steps", 10), ("degree", 4),
                          ("reference_starts", 1), ("reference_every", 0)):  # fmt: skip
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
                raise ValueError(f"{name}: must be an integer >= {low}, got {value!r}")
        if not (math.isfinite(self.duration) and self.duration > 0):
            raise ValueError(f"duration: must be > 0 s, got {self.duration!r}")
        if not 0 < self.continuation_deg <= 180:
            raise ValueError(f"continuation_deg: must lie in (0, 180], got {self.continuation_deg}")


# ---------------------------------------------------------------------------
# One slew
# ---------------------------------------------------------------------------


def slew_features(initial_attitude: np.ndarray, gimbal_angles: np.ndarray) -> np.ndarray:
    """The model's inputs ``(..., 11)`` (:data:`INPUT_NAMES`) of slews ``q0 (..., 4)``
    (body relative to the target frame) from gimbal angles ``(..., 4)``.

    The rotation vector of ``q0`` (shortest rotation, scalar part made >= 0) is continuous
    where the quaternion's sign flip is not, and its axis is the same in the body and the
    target frame; ``sin``/``cos`` of the angles are continuous across the ``+-pi`` wrap
    that the observed angles (``arctan2``) have.
    """
    q = np.asarray(initial_attitude, dtype=np.float64)
    q = q * np.where(q[..., :1] < 0.0, -1.0, 1.0)
    v = q[..., 1:]
    s = np.linalg.norm(v, axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(s, q[..., :1])
    # angle / sin(angle / 2) -> 2 as the rotation vanishes
    scale = np.where(s > 1e-12, angle / np.where(s > 1e-12, s, 1.0), 2.0)
    sigma = np.asarray(gimbal_angles, dtype=np.float64)
    return np.concatenate([scale * v, np.sin(sigma), np.cos(sigma)], axis=-1)


def draw_slew(index: int, settings: PlanSettings) -> tuple[str, np.ndarray, np.ndarray]:
    """``(scenario, q0, sigma0)`` of slew ``index``: drawn by its scenario's sampler from
    ``default_rng(seed + index)``, ``q0`` in the target frame with scalar part >= 0."""
    last = index % settings.yaw_every == settings.yaw_every - 1
    scenario = "paper_yaw_offset" if last else "random"
    rng = np.random.default_rng(settings.seed + index)
    ic = SCENARIOS[scenario](rng, ScenarioSettings(), CMGCluster())
    q0 = physics.quaternion_multiply(
        physics.quaternion_conjugate(ic.target_quaternion), ic.quaternion
    )
    q0 = q0 / np.linalg.norm(q0)
    return scenario, q0 * (1.0 if q0[0] >= 0 else -1.0), np.array(ic.gimbal_angles, float)


def slew_problem(q0: np.ndarray, sigma0: np.ndarray, settings: PlanSettings) -> OpenLoopProblem:
    """The open-loop problem of a slew, as ``ReferencePolicy`` poses an episode's."""
    return OpenLoopProblem(
        initial_attitude=q0,
        target_attitude=np.array([1.0, 0.0, 0.0, 0.0]),
        duration=settings.duration,
        initial_gimbal_angles=sigma0,
        degree=settings.degree,
        steps=settings.steps,
    )


def continuation_plan(problem: OpenLoopProblem, continuation_deg: float = 30.0) -> Any:
    """The label of a slew: :func:`~baselines.open_loop.optimize`'s plan reached by
    continuation in the slew angle from the rest plan ``x = 0`` (module docstring).
    Raises ``RuntimeError`` when the last step reaches no feasible plan."""
    q0 = problem.initial_attitude * (1.0 if problem.initial_attitude[0] >= 0 else -1.0)
    s = float(np.linalg.norm(q0[1:]))
    angle = 2.0 * math.atan2(s, q0[0])
    axis = q0[1:] / s if s > 0 else np.zeros(3)
    n = max(1, math.ceil(math.degrees(angle) / continuation_deg - 1e-9))
    warm = np.zeros((problem.degree, 4))
    for k in range(1, n):
        half = 0.5 * angle * k / n
        step = dataclasses.replace(
            problem, initial_attitude=np.concatenate([[math.cos(half)], math.sin(half) * axis])
        )
        # a loose intermediate solve: only a warm start for the next angle
        warm = multistart(step, starts=0, initial=warm)[0].coefficients
    return optimize(problem, starts=0, refine=1, initial=warm)


def _status(solution: Any) -> int:
    return STATUS_CONVERGED if solution.diagnostics["success"] else STATUS_NOT_CONVERGED


def solve_chunk(settings: dict[str, Any], start: int, stop: int) -> dict[str, np.ndarray]:
    """The arrays (module docstring) of slews ``start .. stop - 1``: a Ray task (plain
    data in and out), on one BLAS thread wherever it runs."""
    from baselines.campaign import one_blas_thread

    cfg = PlanSettings(**settings)
    n = stop - start
    nx = 2 * 4  # the degree-4 basis with the gimbals' return: 2 parameters per gimbal
    out: dict[str, np.ndarray] = {
        "seed": np.arange(start, stop, dtype=np.int64) + cfg.seed,
        "scenario": np.zeros(n, np.int8),
        "initial_attitude": np.zeros((n, 4)),
        "gimbal_angles": np.zeros((n, 4)),
        "duration": np.full(n, cfg.duration),
        "inputs": np.zeros((n, len(INPUT_NAMES))),
        "parameters": np.full((n, nx), np.nan),
        "coefficients": np.full((n, cfg.degree, 4), np.nan),
        "min_measure": np.full(n, np.nan),
        "status": np.full(n, STATUS_ERROR, np.int8),
        "solve_time": np.zeros(n),
        "reference_min_measure": np.full(n, np.nan),
        "reference_parameters": np.full((n, nx), np.nan),
        "reference_status": np.full(n, -1, np.int8),
        "reference_time": np.full(n, np.nan),
    }
    if cfg.degree != 4:
        raise ValueError(f"degree: the dataset's array format holds degree 4, got {cfg.degree}")
    with one_blas_thread():
        for row, index in enumerate(range(start, stop)):
            scenario, q0, sigma0 = draw_slew(index, cfg)
            out["scenario"][row] = SCENARIO_NAMES.index(scenario)
            out["initial_attitude"][row], out["gimbal_angles"][row] = q0, sigma0
            out["inputs"][row] = slew_features(q0, sigma0)
            problem = slew_problem(q0, sigma0, cfg)
            t0 = time.perf_counter()
            try:
                sol = continuation_plan(problem, cfg.continuation_deg)
                out["parameters"][row] = plan_parameters(problem, sol.coefficients)
                out["coefficients"][row] = sol.coefficients
                out["min_measure"][row] = sol.diagnostics["grid_min_singularity_measure"]
                out["status"][row] = _status(sol)
            except RuntimeError:
                out["status"][row] = STATUS_INFEASIBLE
            out["solve_time"][row] = time.perf_counter() - t0
            if cfg.reference_every and index % cfg.reference_every == 0:
                t0 = time.perf_counter()
                try:
                    ref = optimize(problem, starts=cfg.reference_starts, refine=1, seed=0)
                    out["reference_min_measure"][row] = ref.diagnostics[
                        "grid_min_singularity_measure"
                    ]
                    out["reference_parameters"][row] = plan_parameters(problem, ref.coefficients)
                    out["reference_status"][row] = _status(ref)
                except RuntimeError:
                    out["reference_status"][row] = STATUS_INFEASIBLE
                out["reference_time"][row] = time.perf_counter() - t0
    return out


# ---------------------------------------------------------------------------
# The file
# ---------------------------------------------------------------------------


def digest(arrays: dict[str, np.ndarray]) -> str:
    """SHA-256 of every array but the wall times and ``meta`` (keys sorted, little-endian)."""
    h = hashlib.sha256()
    for key in sorted(k for k in arrays if k not in _TIMING_KEYS and k != "meta"):
        a = np.ascontiguousarray(arrays[key])
        h.update(key.encode())
        h.update(str(a.shape).encode())
        h.update(a.astype(a.dtype.newbyteorder("<"), copy=False).tobytes())
    return h.hexdigest()


@dataclass(frozen=True, eq=False)
class PlanDataset:
    """The arrays of a plan dataset (module docstring) and its settings."""

    arrays: dict[str, np.ndarray]
    settings: PlanSettings

    def __len__(self) -> int:
        return int(self.arrays["seed"].shape[0])

    def __getitem__(self, key: str) -> np.ndarray:
        return self.arrays[key]

    @property
    def digest(self) -> str:
        """The training-set digest (:func:`digest`)."""
        return digest(self.arrays)

    def meta(self) -> dict[str, Any]:
        """The ``meta`` JSON object of the file."""
        return {
            "format": FORMAT,
            "version": FORMAT_VERSION,
            "settings": dataclasses.asdict(self.settings),
            "scenarios": list(SCENARIO_NAMES),
            "inputs": list(INPUT_NAMES),
            "digest": self.digest,
        }

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the dataset as ``.npz`` (atomically: a kill leaves no partial file)."""
        from cmg_gym.io import atomic_write

        arrays = {k: self.arrays[k] for k in _KEYS}
        meta = np.array(json.dumps(self.meta(), sort_keys=True))

        def write(tmp: Path) -> None:
            with open(tmp, "wb") as f:
                np.savez(f, meta=meta, **arrays)

        return atomic_write(path, write)


def load_plans(path: str | os.PathLike[str]) -> PlanDataset:
    """Read and check a dataset written by :meth:`PlanDataset.save`.

    ``ValueError``, one line naming the file, if it is truncated or not a zip (npz), a
    member fails its CRC, a key is missing or of another shape or dtype, or the arrays do
    not match the recorded digest. ``FileNotFoundError`` if it is missing.
    """
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"plans: {p} not found")
    try:
        with np.load(p, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (zipfile.BadZipFile, OSError, ValueError, EOFError) as exc:
        reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ValueError(f"plans: {p} is not a readable plan dataset ({reason})") from None
    try:
        meta = json.loads(str(arrays.pop("meta")))
        if meta.get("format") != FORMAT or meta.get("version") != FORMAT_VERSION:
            raise ValueError(f"not a '{FORMAT}' version {FORMAT_VERSION} file")
        settings = PlanSettings(**meta["settings"])
        missing = [k for k in _KEYS if k not in arrays]
        if missing:
            raise ValueError(f"missing arrays {missing}")
        n = arrays["seed"].shape[0]
        if any(arrays[k].shape[:1] != (n,) for k in _KEYS):
            raise ValueError("arrays of different lengths")
        if arrays["inputs"].shape != (n, len(INPUT_NAMES)):
            raise ValueError(f"inputs of shape {arrays['inputs'].shape}")
        if digest(arrays) != meta["digest"]:
            raise ValueError("the arrays do not match the recorded digest")
    except (KeyError, TypeError, ValueError, json.JSONDecodeError) as exc:
        detail = f"missing field {exc}" if isinstance(exc, KeyError) else str(exc)
        raise ValueError(f"plans: {p} is a corrupted plan dataset: {detail}") from None
    return PlanDataset({k: arrays[k] for k in _KEYS}, settings)


def concatenate(parts: list[PlanDataset]) -> PlanDataset:
    """The datasets of one campaign's chunks (same settings), in the given order."""
    if not parts:
        raise ValueError("concatenate: no chunks")
    settings = parts[0].settings
    if any(p.settings != settings for p in parts):
        raise ValueError("concatenate: chunks of different settings")
    return PlanDataset({k: np.concatenate([p.arrays[k] for p in parts]) for k in _KEYS}, settings)


# ---------------------------------------------------------------------------
# The campaign
# ---------------------------------------------------------------------------


def _chunk_path(out: Path, start: int, stop: int) -> Path:
    return out / "chunks" / f"plans_{start:07d}_{stop:07d}.npz"


def run_campaign(
    slews: int,
    out: str | os.PathLike[str],
    settings: PlanSettings,
    chunk: int = 50,
    max_minutes: float | None = None,
    resume: bool = False,
    ray: bool | str | None = None,
    progress: bool = True,
) -> tuple[PlanDataset | None, dict[str, Any]]:
    """Solve slews ``0 .. slews - 1`` in chunks of ``chunk`` (module docstring) and merge
    the chunks done into ``out/plans.npz``.

    No chunk is started after ``max_minutes`` (those running finish). Without ``resume``
    an ``out`` holding chunks is refused; with it, chunks already there are kept (and must
    have these settings). Returns the merged dataset (None if no chunk is done) and a
    summary: chunks done and pending, slews, status counts, wall time.
    """
    from baselines.campaign import chunks as chunk_bounds
    from baselines.cluster import runner

    if isinstance(slews, bool) or not isinstance(slews, (int, np.integer)) or slews < 1:
        raise ValueError(f"slews: must be an integer >= 1, got {slews!r}")
    if max_minutes is not None and not max_minutes > 0:
        raise ValueError(f"max_minutes: must be > 0, got {max_minutes}")
    out = Path(out)
    bounds = chunk_bounds(int(slews), chunk)
    existing = sorted((out / "chunks").glob("plans_*.npz")) if (out / "chunks").is_dir() else []
    if existing and not resume:
        raise ValueError(f"out: {out} already holds {len(existing)} chunks; pass --resume")
    done: dict[tuple[int, int], PlanDataset] = {}
    for start, stop in bounds:
        path = _chunk_path(out, start, stop)
        if path.exists():
            part = load_plans(path)
            if part.settings != settings:
                raise ValueError(
                    f"out: {path} was made with other settings ({part.settings}); use another --out"
                )
            done[(start, stop)] = part
    pending = [(start, stop) for start, stop in bounds if (start, stop) not in done]
    t0 = time.monotonic()
    deadline = None if max_minutes is None else t0 + 60.0 * max_minutes
    plain = dataclasses.asdict(settings)
    tasks = [(plain, start, stop) for start, stop in pending]
    stopped = False
    if tasks:
        with runner(ray, progress=progress) as run:
            for i, arrays in run.imap(solve_chunk, tasks, desc="plan chunks"):
                start, stop = pending[i]
                part = PlanDataset(arrays, settings)
                part.save(_chunk_path(out, start, stop))
                done[(start, stop)] = part
                if deadline is not None and time.monotonic() > deadline:
                    stopped = True
                    break
    parts = [done[b] for b in bounds if b in done]
    merged = concatenate(parts) if parts else None
    if merged is not None:
        merged.save(out / "plans.npz")
    status = [] if merged is None else merged["status"].tolist()
    summary = {
        "slews_asked": int(slews),
        "slews_done": 0 if merged is None else len(merged),
        "chunks_done": len(parts),
        "chunks_pending": len(bounds) - len(parts),
        "stopped_by_max_minutes": stopped,
        "status_counts": {str(s): status.count(s) for s in range(4)},
        "wall_time_s": time.monotonic() - t0,
        "digest": None if merged is None else merged.digest,
        "file": None if merged is None else str(out / "plans.npz"),
    }
    return merged, summary


def build_parser(parser: argparse.ArgumentParser | None = None) -> argparse.ArgumentParser:
    """The arguments of ``python -m baselines.plan_dataset`` / ``cmg-gym plans``."""
    from baselines.cluster import add_ray_argument

    p = parser or argparse.ArgumentParser(
        prog="python -m baselines.plan_dataset", description=__doc__.splitlines()[0]
    )
    p.add_argument("--slews", type=int, required=True, help="slews 0 .. N-1 of the campaign")
    p.add_argument("--seed", type=int, default=0, help="slew i is drawn from seed + i")
    p.add_argument("--out", required=True, help="directory: chunks/ and plans.npz")
    p.add_argument("--chunk", type=int, default=50, help="slews per task (default 50)")
    p.add_argument("--max-minutes", type=float, default=None, help="start no chunk after this")
    p.add_argument("--resume", action="store_true", help="keep the chunks already in --out")
    p.add_argument("--yaw-every", type=int, default=10, help="every k-th slew is paper_yaw_offset")
    p.add_argument(
        "--reference-every", type=int, default=1,
        help="also solve every k-th slew as the reference planner does (0: never)",
    )  # fmt: skip
    p.add_argument("--json", metavar="PATH", help="write the summary as JSON")
    add_ray_argument(p, "solve the chunks")
    return p


def main(args: argparse.Namespace) -> int:
    """Run the campaign of parsed arguments; print (and optionally write) the summary."""
    from cmg_gym.io import write_json

    settings = PlanSettings(
        seed=args.seed, yaw_every=args.yaw_every, reference_every=args.reference_every
    )
    _, summary = run_campaign(
        args.slews, args.out, settings, chunk=args.chunk, max_minutes=args.max_minutes,
        resume=args.resume, ray=args.ray,
    )  # fmt: skip
    print(json.dumps(summary, indent=2))
    if args.json:
        write_json(args.json, summary)
    return 0


def register(subparsers: Any) -> None:
    """Add ``cmg-gym plans``: the plan dataset campaign."""
    p = subparsers.add_parser(
        "plans",
        help="solve the paper's open-loop problem for many slews (a learned planner's dataset)",
        description=__doc__.splitlines()[0],
    )
    build_parser(p)
    p.set_defaults(func=main)


if __name__ == "__main__":
    try:
        sys.exit(main(build_parser().parse_args()))
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(2)

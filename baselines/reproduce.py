"""Reproduce Vadali & Krishnan (1995): Figures 1-12, the yaw-offset sweep, headline numbers.

The open-loop figures (1-5) plot the shipped (or a freshly solved) plan of the
paper's slew. The closed-loop figures run ``CMGSlew-v0`` itself, driven by
:class:`~baselines.reference.ReferencePolicy` from a 20 deg initial yaw offset:
pseudoinverse steering (Eq. 9, Figs. 6-9) and null-motion steering (Eqs. 10 and
19, Figs. 10-12). The sweep runs both laws over a range of initial yaw offsets
in one batched env and reports the largest offset, on each side, whose closed
loop keeps ``m >= SINGULARITY_THRESHOLD``, and whether the singularity met
beyond it is momentum saturation or internal.
"""

from __future__ import annotations

import math
import shutil
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import cmg_gym  # noqa: F401  (registers CMGSlew-v0)
from baselines.null_motion import decompose, open_loop_null_motion
from baselines.open_loop import (
    PAPER_SEED,
    PAPER_STARTS,
    OpenLoopSolution,
    multistart,
    optimize,
    paper_problem,
    paper_solution,
    refine_candidate,
)
from baselines.reference import ReferencePolicy
from cmg_gym import physics
from cmg_gym.params import CMGCluster

SINGULARITY_THRESHOLD = 0.1
"""A closed loop "stays away from singularity" while ``m >= 0.1`` (about a ninth of
``m(sigma = 0) = 0.933``; the open-loop plan keeps ``m >= 0.645``)."""

SATURATION_RATIO = 0.95
"""A near-singular state is called saturation when the momentum along its singular
direction ``u_s`` is at least this fraction of the envelope along ``u_s``
(:func:`saturation_ratio`); internal otherwise."""

CLOSED_LOOP_YAW_DEG = 20.0
HORIZON = 200.0
SWEEP_DEG = np.arange(-60.0, 60.01, 1.0)
KEY_FIGURES = (
    "fig01",
    "fig03",
    "fig04",
    "fig05",
    "fig08",
    "fig09",
    "fig10",
    "fig11",
    "fig12",
    "sweep",
)


# ---------------------------------------------------------------------------
# Momentum envelope: saturation or internal singularity
# ---------------------------------------------------------------------------


def envelope_momentum(direction: np.ndarray, cluster: CMGCluster) -> np.ndarray:
    """Largest CMG momentum (N m s) the cluster can point along unit ``direction`` (..., 3).

    CMG i's momentum turns in its gimbal plane, spanned by ``u_i(0)`` and ``u_i(pi/2)``;
    its largest component along ``d`` is ``h |P_i d|`` (``P_i`` the projection on that
    plane), reached by every CMG at once only at the saturation surface.
    """
    a = physics.unit_momenta(np.zeros(4), cluster.pyramid_angle)
    b = physics.unit_momenta(np.full(4, 0.5 * np.pi), cluster.pyramid_angle)
    d = np.asarray(direction, dtype=np.float64)
    along_a, along_b = d @ a, d @ b
    return cluster.wheel_momentum * np.sum(np.hypot(along_a, along_b), axis=-1)


def singular_direction(sigma: np.ndarray, cluster: CMGCluster) -> np.ndarray:
    """Unit direction ``u_s`` (..., 3) of least torque capability: the eigenvector of
    ``Cn Cn^T`` with the smallest eigenvalue (at a singular state, ``C^T u_s = 0``)."""
    cn = physics.unit_jacobian(sigma, cluster.pyramid_angle)
    _, vectors = np.linalg.eigh(cn @ np.swapaxes(cn, -1, -2))
    return vectors[..., :, 0]


def saturation_ratio(sigma: np.ndarray, cluster: CMGCluster) -> np.ndarray:
    """``|u_s . h| / envelope(u_s)`` at gimbal angles ``sigma``, ``u_s`` the singular
    direction: 1 on the saturation surface, below 1 at internal singularities.

    At a singular state every CMG's momentum sits at an extreme of its component along
    ``u_s``; saturation is the case where all of them sit at the same (largest)
    extreme, so the cluster's momentum along ``u_s`` is the envelope's.
    """
    u = singular_direction(sigma, cluster)
    h = physics.cmg_momentum(sigma, cluster)
    return np.abs(np.sum(u * h, axis=-1)) / envelope_momentum(u, cluster)


# ---------------------------------------------------------------------------
# Runs
# ---------------------------------------------------------------------------


def _yaw_quaternion(yaw_deg: np.ndarray | float) -> np.ndarray:
    yaw = np.radians(np.asarray(yaw_deg, dtype=np.float64))
    angles = np.stack([yaw, np.full_like(yaw, math.radians(-30.0)), np.zeros_like(yaw)], axis=-1)
    return physics.euler321_to_quaternion(angles)


def closed_loop_run(
    solution: OpenLoopSolution,
    yaw_offset_deg: float,
    null_motion: bool,
    dt: float = 0.1,
    horizon: float = HORIZON,
) -> dict[str, np.ndarray]:
    """One episode of ``CMGSlew-v0`` (scenario "paper", initial yaw offset set by the
    reset option "quaternion") driven by ReferencePolicy; the recorded histories.

    ``torque`` is each interval's mean CMG torque ``(h(t + dt) - h(t)) / dt`` (Eq. 4),
    ``null`` its null-motion decomposition at the interval's middle (Eqs. 9-11).
    """
    env = gym.make("CMGSlew-v0", scenario="paper", dt=dt, horizon=horizon)
    policy = ReferencePolicy.for_config(
        env.unwrapped.config, null_motion=null_motion, solution=solution
    )
    obs, info = env.reset(options={"quaternion": _yaw_quaternion(yaw_offset_deg)})
    keys = ("time", "quaternion", "omega", "gimbal_angles", "cmg_momentum", "singularity_measure")
    rec: dict[str, list] = {k: [info[k]] for k in keys}
    rec["gimbal_rates"] = []
    done = False
    while not done:
        action, _ = policy.predict(obs)
        obs, _, terminated, truncated, info = env.step(action)
        for k in keys:
            rec[k].append(info[k])
        rec["gimbal_rates"].append(info["gimbal_rates"])
        done = terminated or truncated
    out = {k: np.array(v, dtype=np.float64) for k, v in rec.items()}
    out["torque"] = np.diff(out["cmg_momentum"], axis=0) / dt
    sigma_mid = out["gimbal_angles"][:-1] + 0.5 * dt * out["gimbal_rates"]
    nm = decompose(physics.cmg_jacobian(sigma_mid, solution.problem.cluster), out["gimbal_rates"])
    out["null_rates"] = nm.null_rates
    out["null_amount"] = nm.amount
    out["final_attitude_error_deg"] = np.array(info["attitude_error_deg"])
    return out


def yaw_sweep(
    solution: OpenLoopSolution,
    offsets_deg: np.ndarray = SWEEP_DEG,
    dt: float = 0.1,
    horizon: float = HORIZON,
    progress: bool = False,
) -> dict[str, Any]:
    """Both steering laws over initial yaw offsets, in one batched env.

    Returns per law the minimum ``m`` and final attitude error of each offset, the
    saturation ratio at each run's least-singular moment, and the largest offsets
    (each sign) up to which every run keeps ``m >= SINGULARITY_THRESHOLD``.
    """
    offsets = np.asarray(offsets_deg, dtype=np.float64)
    n = offsets.size
    envs = gym.make_vec("CMGSlew-v0", num_envs=2 * n, scenario="paper", dt=dt, horizon=horizon)
    cfg = envs.unwrapped.config if hasattr(envs, "unwrapped") else envs.config
    policies = [
        ReferencePolicy.for_config(cfg, null_motion=False, solution=solution),
        ReferencePolicy.for_config(cfg, null_motion=True, solution=solution),
    ]
    q0 = _yaw_quaternion(np.concatenate([offsets, offsets]))
    obs, info = envs.reset(options={"quaternion": q0})
    m_min = np.array(info["singularity_measure"], dtype=np.float64)
    sigma_at_min = np.array(info["gimbal_angles"], dtype=np.float64)
    steps = cfg.max_steps
    iterator: Any = range(steps)
    if progress:
        from tqdm import tqdm

        iterator = tqdm(iterator, desc="yaw sweep", unit="step", leave=False)
    for _ in iterator:
        actions = np.concatenate([policies[0].predict(obs[:n])[0], policies[1].predict(obs[n:])[0]])
        obs, _, _, _, info = envs.step(actions)
        m = np.asarray(info["singularity_measure"])
        lower = m < m_min
        m_min = np.where(lower, m, m_min)
        sigma_at_min[lower] = info["gimbal_angles"][lower]
    ratio = saturation_ratio(sigma_at_min, cfg.cluster)
    error = np.asarray(info["attitude_error_deg"], dtype=np.float64)
    out: dict[str, Any] = {
        "yaw_offsets_deg": offsets.tolist(),
        "singularity_threshold": SINGULARITY_THRESHOLD,
        "saturation_ratio_threshold": SATURATION_RATIO,
    }
    for i, law in enumerate(("pseudoinverse", "null_motion")):
        sl = slice(i * n, (i + 1) * n)
        out[law] = _sweep_summary(offsets, m_min[sl], ratio[sl], error[sl])
    return out


MET_SINGULARITY = 0.01
"""Below this ``m`` a run has met the singularity; it is classified there."""


def _sweep_summary(
    offsets: np.ndarray, m_min: np.ndarray, ratio: np.ndarray, error: np.ndarray
) -> dict[str, Any]:
    """Largest clear offset on each side, and the kind of singularity met beyond it,
    classified at the first offset whose run gets below ``MET_SINGULARITY`` (or, if
    none does, at the closest approach beyond the limit)."""
    ok = m_min >= SINGULARITY_THRESHOLD
    limits: dict[str, Any] = {}
    for sign, name in ((1.0, "positive"), (-1.0, "negative")):
        side = np.flatnonzero(sign * offsets >= 0)
        side = side[np.argsort(np.abs(offsets[side]))]
        bad = np.flatnonzero(~ok[side])
        last_ok = side[bad[0] - 1] if bad.size else side[-1]
        limits[f"max_offset_{name}_deg"] = float(offsets[last_ok])
        if not bad.size:
            limits[f"beyond_{name}"] = None
            continue
        failing = side[bad[0] :]
        met = [j for j in failing if m_min[j] < MET_SINGULARITY]
        j = met[0] if met else failing[np.argmin(m_min[failing])]
        limits[f"beyond_{name}"] = {
            "yaw_offset_deg": float(offsets[j]),
            "min_singularity_measure": float(m_min[j]),
            "saturation_ratio": float(ratio[j]),
            "kind": "saturation" if ratio[j] >= SATURATION_RATIO else "internal",
        }
    return {
        "min_singularity_measure": m_min.tolist(),
        "saturation_ratio_at_min": ratio.tolist(),
        "final_attitude_error_deg": error.tolist(),
        **limits,
    }


def plan_dependence(
    starts: int = 24, seed: int = PAPER_SEED, dt: float = 0.1, progress: bool = False
) -> list[dict[str, Any]]:
    """The sweep limits of distinct local optima of Eq. (8) for the paper's slew.

    Phase-1 optimizer runs (:func:`~baselines.open_loop.multistart`, the settings of
    :func:`~baselines.open_loop.optimize`) from ``starts`` random starts; each distinct
    optimum with ``min m >= 0.45`` (to 0.01) is refined and swept over +-60 deg in 2 deg steps with
    null-motion steering. Also reports the largest ``|h_z|`` (body z, where the 15 deg
    pyramid holds only ``4 h sin(delta) = 1.04 h``) each plan uses in its first 30 s,
    while the closed loop removes the initial yaw error.
    """
    problem = paper_problem()
    plans: dict[float, OpenLoopSolution] = {}
    for run in multistart(problem, starts, seed, progress=progress):
        key = round(-run.objective, 2)
        if not run.feasible or key < 0.45 or key in plans:
            continue
        best = refine_candidate(problem, run)
        if best.feasible:
            plans[key] = best.solution()
    rows = []
    early = np.linspace(0.0, 30.0, 61)
    unique = {round(sol.min_singularity_measure(), 3): sol for sol in plans.values()}
    for _, sol in sorted(unique.items(), reverse=True):
        sw = yaw_sweep(sol, np.arange(-60.0, 60.01, 2.0), dt=dt)["null_motion"]
        hz = sol.cmg_momentum(early)[:, 2] / sol.problem.cluster.wheel_momentum
        rows.append(
            {
                "min_singularity_measure": sol.min_singularity_measure(),
                "max_offset_negative_deg": sw["max_offset_negative_deg"],
                "max_offset_positive_deg": sw["max_offset_positive_deg"],
                "beyond_negative": None
                if sw["beyond_negative"] is None
                else sw["beyond_negative"]["kind"],
                "beyond_positive": None
                if sw["beyond_positive"] is None
                else sw["beyond_positive"]["kind"],
                "h_z_first_30_s_over_wheel": [float(hz.min()), float(hz.max())],
            }
        )
    return rows


# ---------------------------------------------------------------------------
# Figures
# ---------------------------------------------------------------------------


def _figure(panels: int, title: str) -> tuple[Any, Any]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(panels, 1, figsize=(6.4, 2.5 * panels + 0.4), sharex=True)
    fig.suptitle(title, fontsize=10)
    return fig, np.atleast_1d(axes)


def _save(fig: Any, path: Path, xlabel: str = "time (s)") -> Path:
    import matplotlib.pyplot as plt

    fig.axes[-1].set_xlabel(xlabel)
    for ax in fig.axes:
        ax.grid(True, alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7, loc="best", ncol=4)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def _lines(ax: Any, t: np.ndarray, y: np.ndarray, labels: list[str], ylabel: str) -> None:
    for i, lab in enumerate(labels):
        ax.plot(t, y[:, i], label=lab, lw=1.2)
    ax.set_ylabel(ylabel)


GIMBALS = [f"σ{i}" for i in range(1, 5)]
AXES = ["x", "y", "z"]
EULER = ["yaw", "pitch", "roll"]


def open_loop_figures(sol: OpenLoopSolution, out: Path) -> list[Path]:
    """Figures 1-5 of the paper, for the plan ``sol``."""
    t = np.linspace(0.0, sol.final_time, 1501)
    euler = np.degrees(np.unwrap(physics.quaternion_to_euler321(sol.quaternion(t)), axis=0))
    nm = open_loop_null_motion(sol, t)
    paths = []
    fig, ax = _figure(2, "Fig. 1  Open-loop attitude and angular velocity")
    _lines(ax[0], t, euler, EULER, "3-2-1 Euler angles (deg)")
    _lines(ax[1], t, np.degrees(sol.body_rate(t)), [f"ω{a}" for a in AXES], "body rate (deg/s)")
    paths.append(_save(fig, out / "fig01.png"))
    fig, ax = _figure(2, "Fig. 2  Open-loop CMG torque and momentum")
    _lines(ax[0], t, sol.cmg_torque(t), [f"τ{a}" for a in AXES], "CMG torque Cσ̇ (N m)")
    _lines(ax[1], t, sol.cmg_momentum(t), [f"h{a}" for a in AXES], "CMG momentum (N m s)")
    paths.append(_save(fig, out / "fig02.png"))
    fig, ax = _figure(2, "Fig. 3  Open-loop gimbal angles and rates")
    _lines(ax[0], t, np.degrees(sol.gimbal_angles(t)), GIMBALS, "gimbal angle (deg)")
    _lines(ax[1], t, np.degrees(sol.gimbal_rates(t)), GIMBALS, "gimbal rate (deg/s)")
    paths.append(_save(fig, out / "fig03.png"))
    fig, ax = _figure(1, "Fig. 4  Open-loop singularity measure")
    ax[0].plot(t, sol.singularity_measure(t), lw=1.4)
    ax[0].set_ylabel("m = det(Cn Cn^T)")
    ax[0].set_ylim(0.0, 1.0)
    paths.append(_save(fig, out / "fig04.png"))
    fig, ax = _figure(2, "Fig. 5  Open-loop null motion")
    _lines(ax[0], t, np.degrees(nm.null_rates), GIMBALS, "null gimbal rate (deg/s)")
    ax[1].plot(t, np.degrees(nm.amount), lw=1.4)
    ax[1].axhline(0.0, color="k", lw=0.6)
    ax[1].set_ylabel("amount a (deg/s)")
    paths.append(_save(fig, out / "fig05.png"))
    return paths


def closed_loop_figures(
    sol: OpenLoopSolution, pinv: dict[str, np.ndarray], null: dict[str, np.ndarray], out: Path
) -> list[Path]:
    """Figures 6-12: the 20 deg yaw-offset closed loop, without and with null motion."""
    paths = []
    yaw = f"{CLOSED_LOOP_YAW_DEG:g} deg yaw offset"
    t, tm = pinv["time"], pinv["time"][1:]
    euler = np.degrees(np.unwrap(physics.quaternion_to_euler321(pinv["quaternion"]), axis=0))
    fig, ax = _figure(
        2, f"Fig. 6  Closed-loop attitude and angular velocity ({yaw}, no null motion)"
    )
    _lines(ax[0], t, euler, EULER, "3-2-1 Euler angles (deg)")
    _lines(ax[1], t, np.degrees(pinv["omega"]), [f"ω{a}" for a in AXES], "body rate (deg/s)")
    paths.append(_save(fig, out / "fig06.png"))
    fig, ax = _figure(2, f"Fig. 7  Closed-loop CMG torque and momentum ({yaw}, no null motion)")
    _lines(ax[0], tm, pinv["torque"], [f"τ{a}" for a in AXES], "CMG torque Cσ̇ (N m)")
    _lines(ax[1], t, pinv["cmg_momentum"], [f"h{a}" for a in AXES], "CMG momentum (N m s)")
    paths.append(_save(fig, out / "fig07.png"))
    t_ref = np.linspace(0.0, t[-1], 801)
    for run, num, label in ((pinv, 8, "no null motion"), (null, 10, "with null motion")):
        fig, ax = _figure(2, f"Fig. {num}  Closed-loop gimbal angles and rates ({yaw}, {label})")
        _lines(ax[0], run["time"], np.degrees(run["gimbal_angles"]), GIMBALS, "gimbal angle (deg)")
        ax[0].set_prop_cycle(None)
        for i in range(4):
            ax[0].plot(t_ref, np.degrees(sol.gimbal_angles(t_ref)[:, i]), "--", lw=0.8, alpha=0.7)
        ax[0].text(
            0.99, 0.03, "dashed: open-loop σ_R", transform=ax[0].transAxes, ha="right", fontsize=7
        )
        _lines(
            ax[1], run["time"][1:], np.degrees(run["gimbal_rates"]), GIMBALS, "gimbal rate (deg/s)"
        )
        paths.append(_save(fig, out / f"fig{num:02d}.png"))
        fig, ax = _figure(1, f"Fig. {num + 1}  Closed-loop singularity measure ({yaw}, {label})")
        ax[0].plot(run["time"], run["singularity_measure"], lw=1.4, label="closed loop")
        ax[0].plot(t_ref, sol.singularity_measure(t_ref), "--", lw=1.0, label="open-loop plan")
        ax[0].set_ylabel("m = det(Cn Cn^T)")
        ax[0].set_ylim(0.0, 1.0)
        paths.append(_save(fig, out / f"fig{num + 1:02d}.png"))
    fig, ax = _figure(2, f"Fig. 12  Closed-loop null motion ({yaw}, with null motion)")
    _lines(
        ax[0], null["time"][1:], np.degrees(null["null_rates"]), GIMBALS, "null gimbal rate (deg/s)"
    )
    ax[1].plot(null["time"][1:], np.degrees(null["null_amount"]), lw=1.4)
    ax[1].axhline(0.0, color="k", lw=0.6)
    ax[1].set_ylabel("amount a (deg/s)")
    paths.append(_save(fig, out / "fig12.png"))
    return paths


def sweep_figure(sweep: dict[str, Any], out: Path) -> Path:
    """Minimum m of the closed loop against the initial yaw offset, both laws."""
    fig, ax = _figure(2, "Initial yaw-offset sweep (closed loop tracking the paper's plan)")
    x = np.array(sweep["yaw_offsets_deg"])
    for law, style in (("pseudoinverse", "-o"), ("null_motion", "-s")):
        ax[0].plot(x, sweep[law]["min_singularity_measure"], style, ms=2.5, lw=1, label=law)
        m = np.array(sweep[law]["min_singularity_measure"])
        ratio = np.where(m < 0.3, sweep[law]["saturation_ratio_at_min"], np.nan)
        ax[1].plot(x, ratio, style, ms=2.5, lw=1, label=law)
    ax[0].axhline(SINGULARITY_THRESHOLD, color="r", lw=0.8, ls="--", label="threshold")
    ax[0].set_ylabel("min m over the run")
    ax[1].axhline(SATURATION_RATIO, color="r", lw=0.8, ls="--", label="saturation")
    ax[1].set_ylabel("|u_s·h| / envelope(u_s)\nat min m (where m < 0.3)")
    return _save(fig, out / "sweep.png", xlabel="initial yaw offset (deg)")


# ---------------------------------------------------------------------------
# The whole reproduction
# ---------------------------------------------------------------------------


def _run_summary(run: dict[str, np.ndarray], sol: OpenLoopSolution) -> dict[str, Any]:
    t = run["time"]
    tracking = np.degrees(np.abs(run["gimbal_angles"] - sol.gimbal_angles(t)).max(axis=-1))
    first = run["torque"][: max(1, int(round(10.0 / (t[1] - t[0]))))]
    return {
        "min_singularity_measure": float(run["singularity_measure"].min()),
        "final_singularity_measure": float(run["singularity_measure"][-1]),
        "final_attitude_error_deg": float(run["final_attitude_error_deg"]),
        "final_body_rate_deg_per_s": float(np.degrees(np.linalg.norm(run["omega"][-1]))),
        "final_gimbal_angles_deg": np.degrees(run["gimbal_angles"][-1]).tolist(),
        "max_gimbal_rate_deg_per_s": float(np.degrees(np.abs(run["gimbal_rates"]).max())),
        "max_torque_first_10_s": float(np.linalg.norm(first, axis=-1).max()),
        "max_torque_after_10_s": float(np.linalg.norm(run["torque"][len(first) :], axis=-1).max()),
        "max_gimbal_tracking_error_deg_after_s": {
            str(int(t0)): float(tracking[t >= t0].max()) for t0 in (0.0, 50.0, 75.0, 100.0)
        },
        "max_null_rate_deg_per_s": float(np.degrees(np.abs(run["null_rates"]).max())),
    }


def _sign_changes(t: np.ndarray, a: np.ndarray, floor: float) -> list[float]:
    """Times where ``a`` changes sign, ignoring stretches with ``|a| < floor``."""
    big = np.abs(a) >= floor
    ts, sg = t[big], np.sign(a[big])
    flips = np.flatnonzero(sg[1:] != sg[:-1])
    return [float(0.5 * (ts[i] + ts[i + 1])) for i in flips]


def reproduce(
    out: str | Path = "reproduction",
    dt: float = 0.1,
    solve: bool = False,
    progress: bool = False,
    sweep_offsets_deg: np.ndarray = SWEEP_DEG,
    local_optima_starts: int = 24,
) -> dict[str, Any]:
    """Write Figures 1-12 and ``sweep.png`` to ``out``; return the headline numbers.

    ``local_optima_starts`` > 0 adds :func:`plan_dependence` (key ``"plan_dependence"``).
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    stages = ["open loop", "closed loop, pseudoinverse", "closed loop, null motion", "sweep"]
    if local_optima_starts > 0:
        stages.append("local optima")
    bar: Any = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(stages), desc="reproduce", unit="stage")

    def advance(name: str) -> None:
        if bar is not None:
            bar.set_postfix_str(name)
            bar.update(1)

    if solve:
        sol = optimize(paper_problem(), starts=PAPER_STARTS, seed=PAPER_SEED, progress=progress)
    else:
        sol = paper_solution()
    figures = open_loop_figures(sol, out)
    t = np.linspace(0.0, sol.final_time, 3001)
    nm = open_loop_null_motion(sol, t)
    rates = np.abs(sol.gimbal_rates(t))
    open_loop = {
        "min_singularity_measure": sol.min_singularity_measure(),
        "initial_singularity_measure": float(sol.singularity_measure(0.0)),
        "max_gimbal_rate_deg_per_s": math.degrees(sol.max_gimbal_rate()),
        "final_gimbal_angles_deg": np.degrees(sol.gimbal_angles(sol.final_time)).tolist(),
        "max_gimbal_excursion_deg": float(np.degrees(np.abs(sol.gimbal_angles(t)).max())),
        "max_cmg_momentum_over_wheel": float(
            np.linalg.norm(sol.cmg_momentum(t), axis=-1).max() / sol.problem.cluster.wheel_momentum
        ),
        "max_null_rate_deg_per_s": float(np.degrees(np.abs(nm.null_rates).max())),
        "max_null_rate_norm_over_max_rate_norm": float(
            np.linalg.norm(nm.null_rates, axis=-1).max()
            / np.linalg.norm(sol.gimbal_rates(t), axis=-1).max()
        ),
        "rms_null_rate_over_rms_rate": float(
            np.sqrt(np.mean(nm.null_rates**2)) / np.sqrt(np.mean(rates**2))
        ),
        "null_amount_sign_changes_s": _sign_changes(t, nm.amount, 0.02 * np.abs(nm.amount).max()),
        "constraint_residuals": sol.boundary_residuals(),
        "solver": {
            k: sol.diagnostics.get(k)
            for k in ("starts", "feasible_starts", "starts_at_best", "wall_time_s")
        },
    }
    advance(stages[0])
    runs = {}
    for name, null_motion in (("pseudoinverse", False), ("null_motion", True)):
        runs[name] = closed_loop_run(sol, CLOSED_LOOP_YAW_DEG, null_motion, dt=dt)
        advance(stages[1 if name == "pseudoinverse" else 2])
    figures += closed_loop_figures(sol, runs["pseudoinverse"], runs["null_motion"], out)
    sweep = yaw_sweep(sol, sweep_offsets_deg, dt=dt, progress=progress)
    figures.append(sweep_figure(sweep, out))
    advance(stages[3])
    dependence = None
    if local_optima_starts > 0:
        dependence = plan_dependence(local_optima_starts, dt=dt, progress=progress)
        advance(stages[4])
    if bar is not None:
        bar.close()
    return {
        "dt_s": dt,
        "horizon_s": HORIZON,
        "closed_loop_yaw_offset_deg": CLOSED_LOOP_YAW_DEG,
        "open_loop": open_loop,
        "closed_loop": {name: _run_summary(run, sol) for name, run in runs.items()},
        "sweep": sweep,
        "plan_dependence": dependence,
        "figures": [str(p) for p in figures],
    }


def copy_key_figures(out: str | Path, dest: str | Path) -> list[Path]:
    """Copy the figures docs/paper.md shows from ``out`` to ``dest`` as ``paper_<name>.png``."""
    dest = Path(dest)
    dest.mkdir(parents=True, exist_ok=True)
    return [
        Path(shutil.copy2(Path(out) / f"{k}.png", dest / f"paper_{k}.png")) for k in KEY_FIGURES
    ]


def print_summary(results: dict[str, Any]) -> None:
    """The human summary of :func:`reproduce`."""
    ol = results["open_loop"]
    print("open loop (plan of the paper's slew):")
    print(
        f"  min singularity measure  {ol['min_singularity_measure']:.4f} (start {ol['initial_singularity_measure']:.4f})"
    )
    print(f"  max gimbal rate          {ol['max_gimbal_rate_deg_per_s']:.3f} deg/s")
    print(
        "  final gimbal angles      "
        + ", ".join(f"{a:.2e}" for a in ol["final_gimbal_angles_deg"])
        + " deg"
    )
    print(
        f"  null rates               max {ol['max_null_rate_deg_per_s']:.3f} deg/s, RMS {ol['rms_null_rate_over_rms_rate']:.2f} of the total"
    )
    print(
        "  null motion reverses at  "
        + ", ".join(f"{s:.1f}" for s in ol["null_amount_sign_changes_s"])
        + " s"
    )
    print(
        f"closed loop from a {results['closed_loop_yaw_offset_deg']:g} deg yaw offset (dt {results['dt_s']:g} s):"
    )
    for name, r in results["closed_loop"].items():
        print(
            f"  {name:<14s} min m {r['min_singularity_measure']:.4f}, final m {r['final_singularity_measure']:.4f}, "
            f"final error {r['final_attitude_error_deg']:.2e} deg, max rate {r['max_gimbal_rate_deg_per_s']:.2f} deg/s"
        )
        print(
            "  "
            + " " * 14
            + " final gimbal angles "
            + ", ".join(f"{a:.2f}" for a in r["final_gimbal_angles_deg"])
            + " deg"
        )
    sw = results["sweep"]
    print(f"yaw-offset sweep (stays clear while min m >= {sw['singularity_threshold']:g}):")
    for law in ("pseudoinverse", "null_motion"):
        s = sw[law]
        line = f"  {law:<14s} clear from {s['max_offset_negative_deg']:+.0f} to {s['max_offset_positive_deg']:+.0f} deg"
        for side in ("negative", "positive"):
            b = s[f"beyond_{side}"]
            if b is not None:
                line += f"; met at {b['yaw_offset_deg']:+.0f}: m {b['min_singularity_measure']:.1e}, {b['kind']} (|u_s.h|/envelope {b['saturation_ratio']:.2f})"
        print(line)
    if results.get("plan_dependence"):
        print("other local optima of Eq. (8), null-motion closed loop:")
        for row in results["plan_dependence"]:
            lo, hi = row["h_z_first_30_s_over_wheel"]
            print(
                f"  min m {row['min_singularity_measure']:.4f}: clear from {row['max_offset_negative_deg']:+.0f} "
                f"to {row['max_offset_positive_deg']:+.0f} deg; h_z/h in the first 30 s [{lo:+.2f}, {hi:+.2f}]"
            )

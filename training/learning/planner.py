"""Train and evaluate the learned planner (``baselines.learned_plan``).

Training (torch): a tanh MLP from :func:`baselines.plan_dataset.slew_features` to the
label's 8 free plan parameters, mean squared error in standardized units, Adam with a
cosine-decayed rate, on the dataset's usable rows (``status <= 1``: feasible labels; the
others are counted and reported, not used). 10% of the slews (a fixed permutation) are
held out for the validation error. The result is written in the safe format by
:meth:`baselines.learned_plan.PlanModel.save` (safetensors + JSON)::

    python -m training.learning.planner train --data runs/plans/plans.npz \\
        --out baselines/data/learned_plan.json

Evaluation (no torch): on held-out episodes (env seeds of your own), per slew, the plans
of the model (as met onto the target, and polished), of the reference's planner
(``optimize(starts=4, refine=1)``) and of the multi-start optimizer (``optimize()``, 32
starts): min m and planning time; then each of ``reference``, ``learned_plan`` and
``learned_plan_polished`` run closed loop by :func:`baselines.evaluation.evaluate`
(success, final error, min m, gimbal drift, wall time)::

    python -m training.learning.planner evaluate --episodes 50 --seed 7000000 \\
        --json results/learned_plan.json --markdown results/learned_plan.md
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import platform
import sys
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from baselines.learned_plan import PlanModel
from baselines.plan_dataset import PlanDataset, load_plans


def usable_rows(data: PlanDataset) -> np.ndarray:
    """Rows whose label is a feasible plan (``status <= 1``, finite parameters)."""
    ok = data["status"] <= 1
    return ok & np.all(np.isfinite(data["parameters"]), axis=1)


def train_model(
    data: PlanDataset,
    hidden: tuple[int, ...] = (128, 128),
    epochs: int = 3000,
    batch: int = 256,
    learning_rate: float = 3e-3,
    weight_decay: float = 0.0,
    validation: float = 0.1,
    seed: int = 0,
    attitude_weight: float = 0.0,
    progress: bool = True,
) -> tuple[PlanModel, dict[str, Any]]:
    """Fit the model on ``data``'s usable rows; returns it and the training record.

    ``attitude_weight`` > 0 adds to the squared parameter error the squared final-attitude
    miss it linearly causes, ``|J dx|^2`` with ``J`` the label's attitude Jacobian
    (:func:`baselines.open_loop.plan_attitude_jacobian`), so that the network's own plans
    land near the target (what the policies' check looks at)."""
    import torch

    torch.manual_seed(seed)
    torch.set_num_threads(1)
    ok = usable_rows(data)
    x_all = data["inputs"][ok]
    y_all = data["parameters"][ok]
    n = x_all.shape[0]
    if n < 10:
        raise ValueError(f"data: only {n} usable plans (need >= 10)")
    perm = np.random.default_rng(seed).permutation(n)
    n_val = max(1, int(round(validation * n)))
    val, tr = perm[:n_val], perm[n_val:]
    x_mean, x_std = x_all[tr].mean(0), np.maximum(x_all[tr].std(0), 1e-6)
    y_mean, y_std = y_all[tr].mean(0), np.maximum(y_all[tr].std(0), 1e-6)

    def norm(a: np.ndarray, m: np.ndarray, s: np.ndarray) -> Any:
        return torch.tensor((a - m) / s, dtype=torch.float32)

    xt, yt = norm(x_all[tr], x_mean, x_std), norm(y_all[tr], y_mean, y_std)
    jt = None
    if attitude_weight > 0:
        # r(x_label + dx) ~ J dx: weigh the parameter errors by what they miss the target
        # by, in standardized units (J scaled by the outputs' std, normalized to mean 1)
        jac = attitude_jacobians(data, np.flatnonzero(ok)[tr], progress) * y_std
        jac /= math.sqrt(np.mean(np.sum(jac**2, axis=1)))
        jt = torch.tensor(jac, dtype=torch.float32)
    xv, yv = norm(x_all[val], x_mean, x_std), norm(y_all[val], y_mean, y_std)
    sizes = [x_all.shape[1], *hidden, y_all.shape[1]]
    layers: list[Any] = []
    for i in range(len(sizes) - 1):
        layers.append(torch.nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            layers.append(torch.nn.Tanh())
    net = torch.nn.Sequential(*layers)
    opt = torch.optim.Adam(net.parameters(), lr=learning_rate, weight_decay=weight_decay)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=epochs)
    gen = torch.Generator().manual_seed(seed)
    t0 = time.perf_counter()
    history = []
    from tqdm.auto import tqdm

    bar = tqdm(range(epochs), desc="planner epochs", unit="epoch", disable=not progress)
    for epoch in bar:
        order = torch.randperm(xt.shape[0], generator=gen)
        for start in range(0, xt.shape[0], batch):
            idx = order[start : start + batch]
            err = net(xt[idx]) - yt[idx]
            loss = torch.mean(err**2)
            if jt is not None:
                miss = torch.einsum("bij,bj->bi", jt[idx], err)
                loss = loss + attitude_weight * torch.mean(torch.sum(miss**2, dim=1))
            opt.zero_grad()
            loss.backward()
            opt.step()
        sched.step()
        if epoch % 100 == 0 or epoch == epochs - 1:
            with torch.no_grad():
                tl = float(torch.mean((net(xt) - yt) ** 2))
                vl = float(torch.mean((net(xv) - yv) ** 2))
            history.append({"epoch": epoch, "train_mse": tl, "val_mse": vl})
            bar.set_postfix(train=f"{tl:.2e}", val=f"{vl:.2e}")
    linears = [m for m in net if isinstance(m, torch.nn.Linear)]
    model = PlanModel(
        weights=[m.weight.detach().double().numpy().copy() for m in linears],
        biases=[m.bias.detach().double().numpy().copy() for m in linears],
        input_mean=x_mean, input_std=x_std, output_mean=y_mean, output_std=y_std,
    )  # fmt: skip
    # errors in parameter units (rad RMS of gimbal-angle profile) with the float32
    # weights the file holds
    shipped = PlanModel(
        [w.astype(np.float32).astype(np.float64) for w in model.weights],
        [b.astype(np.float32).astype(np.float64) for b in model.biases],
        x_mean, x_std, y_mean, y_std,
    )  # fmt: skip
    err_val = shipped.predict(x_all[val]) - y_all[val]
    err_tr = shipped.predict(x_all[tr]) - y_all[tr]
    raw = validation_residuals(data, np.flatnonzero(ok)[val], shipped)
    record = {
        "validation_network_residual_rad": {
            "median": float(np.median(raw)),
            "p90": float(np.percentile(raw, 90)),
            "p99": float(np.percentile(raw, 99)),
            "max": float(np.max(raw)),
        },
        "dataset_digest": data.digest,
        "dataset_settings": data.meta()["settings"],
        "slews": len(data),
        "usable": int(n),
        "unusable_by_status": {str(s): int(np.sum(data["status"] == s)) for s in (2, 3)},
        "train_rows": int(tr.size),
        "validation_rows": int(val.size),
        "hidden": list(hidden),
        "epochs": int(epochs),
        "batch": int(batch),
        "learning_rate": float(learning_rate),
        "weight_decay": float(weight_decay),
        "attitude_weight": float(attitude_weight),
        "seed": int(seed),
        "train_rmse": float(np.sqrt(np.mean(err_tr**2))),
        "validation_rmse": float(np.sqrt(np.mean(err_val**2))),
        "validation_max_abs": float(np.max(np.abs(err_val))),
        "label_rms": float(np.sqrt(np.mean(y_all**2))),
        "history": history,
        "wall_time_s": time.perf_counter() - t0,
        "torch": torch.__version__,
    }
    return shipped, record


def attitude_jacobians(data: PlanDataset, rows: np.ndarray, progress: bool = True) -> np.ndarray:
    """The labels' final-attitude Jacobians ``(len(rows), 3, 8)`` in the plan parameters."""
    from tqdm.auto import tqdm

    from baselines.open_loop import plan_attitude_jacobian
    from baselines.plan_dataset import slew_problem

    out = np.empty((rows.size, 3, data["parameters"].shape[1]))
    for k, i in enumerate(tqdm(rows, desc="label Jacobians", disable=not progress)):
        problem = slew_problem(data["initial_attitude"][i], data["gimbal_angles"][i], data.settings)
        out[k] = plan_attitude_jacobian(problem, data["parameters"][i])
    return out


def validation_residuals(data: PlanDataset, rows: np.ndarray, model: PlanModel) -> np.ndarray:
    """The final-attitude residual (rad) of the network's own plan, before it is met onto
    the target, on dataset ``rows``: what the policies' check compares with
    ``max_raw_residual``."""
    from baselines.open_loop import plan_from_parameters
    from baselines.plan_dataset import slew_problem

    out = np.empty(rows.size)
    for k, i in enumerate(rows):
        problem = slew_problem(data["initial_attitude"][i], data["gimbal_angles"][i], data.settings)
        x = model.predict(data["inputs"][i])
        out[k] = plan_from_parameters(problem, x, polish=0).diagnostics["attitude_residual_before"]
    return out


def _train(args: argparse.Namespace) -> int:
    parts = [load_plans(p) for p in args.data]
    from baselines.plan_dataset import concatenate

    data = concatenate(parts) if len(parts) > 1 else parts[0]
    model, record = train_model(
        data,
        hidden=tuple(args.hidden),
        epochs=args.epochs,
        batch=args.batch,
        learning_rate=args.learning_rate,
        weight_decay=args.weight_decay,
        seed=args.seed,
        attitude_weight=args.attitude_weight,
    )
    record["data_files"] = [str(p) for p in args.data]
    record["command"] = "python -m training.learning.planner " + " ".join(sys.argv[1:])
    record["date_utc"] = datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")
    s = data.settings
    meta = {
        "problem": {"duration_s": s.duration, "steps": s.steps, "degree": s.degree,
                    "return_gimbals": True, "total_momentum": "zero"},
        "labels": "continuation in the slew angle (baselines.plan_dataset)",
        "trained_on": "slews of the random scenario and (every 10th) paper_yaw_offset",
        "training": record,
    }  # fmt: skip
    path = model.save(args.out, meta)
    print(json.dumps({k: v for k, v in record.items() if k != "history"}, indent=2))
    print(f"wrote {path} and {path.with_suffix('.safetensors')}")
    return 0


# ---------------------------------------------------------------------------
# Evaluation
# ---------------------------------------------------------------------------


def _episode_problem(seed: int, scenario: str) -> Any:
    """The open-loop problem of the episode reset with ``seed`` (float64 draw)."""
    from baselines.plan_dataset import PlanSettings, slew_problem
    from cmg_gym import physics
    from cmg_gym.params import CMGCluster
    from cmg_gym.scenarios import SCENARIOS, ScenarioSettings

    ic = SCENARIOS[scenario](np.random.default_rng(seed), ScenarioSettings(), CMGCluster())
    q0 = physics.quaternion_multiply(
        physics.quaternion_conjugate(ic.target_quaternion), ic.quaternion
    )
    q0 = q0 / np.linalg.norm(q0)
    return slew_problem(
        q0 * (1.0 if q0[0] >= 0 else -1.0), np.asarray(ic.gimbal_angles), PlanSettings()
    )


def _now() -> str:
    return datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")


def _timed(fn: Any) -> tuple[Any, float]:
    """``fn()`` (None for a ``RuntimeError``) and the CPU time it took (s): on a machine
    shared with other jobs, this process's CPU time is what the work costs, where its
    wall time also counts the other jobs' turns."""
    t0 = time.process_time()
    try:
        out = fn()
    except RuntimeError:
        out = None
    return out, time.process_time() - t0


def _inference_cpu_time(model: PlanModel, problem: Any, repeats: int = 1000) -> float:
    """CPU time (s) of one slew's features and forward pass, the mean of ``repeats``."""
    from baselines.plan_dataset import slew_features

    t0 = time.process_time()
    for _ in range(repeats):
        model.predict(slew_features(problem.initial_attitude, problem.initial_gimbal_angles))
    return (time.process_time() - t0) / repeats


def plan_comparison(
    seeds: list[int], scenario: str, model: PlanModel, cache: Path | None = None
) -> list[dict[str, Any]]:
    """Per slew: min m (3001 samples) and planning time of each planner.

    ``cache``: a JSON file of the optimizers' rows by seed (they do not depend on the
    model), read if present and written after each slew; the rows record when and
    where they were measured."""
    from baselines.learned_plan import LearnedPlanPolicy
    from baselines.open_loop import optimize
    from cmg_gym.config import SlewConfig
    from cmg_gym.io import write_json

    config = SlewConfig(scenario=scenario)
    known = json.loads(cache.read_text()) if cache is not None and cache.exists() else {}
    rows = []
    for seed in seeds:
        problem = _episode_problem(seed, scenario)
        row: dict[str, Any] = {"seed": seed}
        for name, polish in (("learned", False), ("learned_polished", True)):
            pol = LearnedPlanPolicy.for_config(config, polish=polish, model=model)
            (sol, reason), dt = _timed(lambda pol=pol, p=problem: pol.learned_solution(p))
            row[f"{name}_min_m"] = sol.min_singularity_measure()
            row[f"{name}_time_s"] = dt
            row[f"{name}_inference_s"] = _inference_cpu_time(model, problem)
            row[f"{name}_residual"] = sol.boundary_residuals()["final_attitude"]
            row[f"{name}_rejected"] = reason
            d = sol.diagnostics
            row[f"{name}_network_residual"] = d.get(
                "start_attitude_residual", d.get("attitude_residual_before")
            )
        key = f"{scenario}/{seed}"
        if key not in known:
            entry = {"measured_utc": _now()}
            for name, kwargs in (("reference", {"starts": 4, "refine": 1}), ("multistart", {})):
                sol, dt = _timed(lambda kw=kwargs, p=problem: optimize(p, seed=0, **kw))
                entry[f"{name}_min_m"] = None if sol is None else sol.min_singularity_measure()
                entry[f"{name}_time_s"] = dt
            known[key] = entry
            if cache is not None:
                write_json(cache, known)
        row.update(known[key])
        rows.append(row)
        print(json.dumps(row), flush=True)
    return rows


def _closed_loop(
    name: str, scenario: str, episodes: int, seed: int, model: PlanModel
) -> dict[str, Any]:
    from baselines.campaign import one_blas_thread
    from baselines.evaluation import evaluate
    from baselines.policies import make_policy
    from cmg_gym.config import SlewConfig

    config = SlewConfig(scenario=scenario)
    kwargs: dict[str, Any] = {"model": model} if name.startswith("learned") else {}
    if name == UNCHECKED:
        # what the network's plans do when tracked whatever the check says (only a plan
        # that cannot be met onto the target still falls back)
        kwargs.update(max_raw_residual=math.inf, min_measure=0.0)
    policy = make_policy(name.removesuffix("_unchecked"), config, **kwargs)
    t0, c0 = time.perf_counter(), time.process_time()
    with one_blas_thread(), warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = evaluate(policy, scenario, episodes, seed, progress=False, policy_name=name)
    out = {
        "policy": name,
        "wall_time_s": time.perf_counter() - t0,
        "cpu_time_s": time.process_time() - c0,
        "aggregate": result.aggregate,
        "episodes": result.episodes,
        "warnings": [str(w.message) for w in caught],
    }
    for attr in ("model_fallbacks", "plan_failures", "plan_times", "inference_times", "events"):
        if hasattr(policy, attr):
            out[attr] = getattr(policy, attr)
    return out


UNCHECKED = "learned_plan_unchecked"
CLOSED_LOOP = ("reference", "reference_replan", "learned_plan", "learned_plan_polished", UNCHECKED)


def one_at_a_time(scenario: str, episodes: int, seed: int, model: PlanModel) -> dict[str, Any]:
    """CPU time per episode (s) of each policy run one episode at a time (a batch of one,
    a fresh policy each), over the first ``episodes`` held-out episodes."""
    from baselines.campaign import one_blas_thread
    from baselines.evaluation import evaluate
    from baselines.policies import make_policy
    from cmg_gym.config import SlewConfig

    out: dict[str, Any] = {"episodes": episodes}
    for name in ("reference_replan", "learned_plan"):
        kwargs = {"model": model} if name.startswith("learned") else {}
        times = []
        for i in range(episodes):
            policy = make_policy(name, SlewConfig(scenario=scenario), **kwargs)
            c0 = time.process_time()
            with one_blas_thread():
                evaluate(policy, scenario, 1, seed + i, progress=False)
            times.append(time.process_time() - c0)
        out[name] = _stats(np.array(times))
    if episodes:
        out["speedup_median"] = out["reference_replan"]["median"] / out["learned_plan"]["median"]
    return out


def _ratio(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.asarray(a, float) / np.asarray(b, float)


def summarize(report: dict[str, Any]) -> dict[str, Any]:
    """The issue's targets against the measured numbers."""
    plans = report["plans"]
    loop = {r["policy"]: r for r in report["closed_loop"]}

    def col(key: str) -> np.ndarray:
        return np.array([np.nan if r[key] is None else r[key] for r in plans], float)

    out: dict[str, Any] = {}
    for name in ("learned", "learned_polished"):
        out[f"{name}_plan_min_m_ratio_to_reference"] = _stats(
            _ratio(col(f"{name}_min_m"), col("reference_min_m"))
        )
        out[f"{name}_plan_min_m_ratio_to_multistart"] = _stats(
            _ratio(col(f"{name}_min_m"), col("multistart_min_m"))
        )
        out[f"{name}_plan_time_s"] = _stats(col(f"{name}_time_s"))
        out[f"{name}_inference_s"] = _stats(col(f"{name}_inference_s"))
        out[f"{name}_rejected"] = int(sum(r[f"{name}_rejected"] is not None for r in plans))
    out["reference_plan_time_s"] = _stats(col("reference_time_s"))
    out["multistart_plan_time_s"] = _stats(col("multistart_time_s"))
    out["polished_speedup_vs_multistart_median"] = float(
        np.median(col("multistart_time_s")) / np.median(col("learned_polished_time_s"))
    )
    ref = loop["reference"]
    for name in CLOSED_LOOP[1:]:
        r = loop[name]
        eps = r["episodes"]
        m = np.array([e["min_singularity_measure"] for e in eps])
        m_ref = np.array([e["min_singularity_measure"] for e in ref["episodes"]])
        out[name] = {
            "success_rate": float(np.mean([e["success"] for e in eps])),
            "final_error_deg_p95": float(np.percentile([e["final_error_deg"] for e in eps], 95)),
            "final_error_deg_max": float(np.max([e["final_error_deg"] for e in eps])),
            "gimbal_drift_deg_median": float(np.median([e["final_gimbal_drift_deg"] for e in eps])),
            "gimbal_drift_deg_max": float(np.max([e["final_gimbal_drift_deg"] for e in eps])),
            "closed_loop_min_m_ratio_to_reference": _stats(m / m_ref),
            "wall_time_s": r["wall_time_s"],
            "cpu_time_s": r["cpu_time_s"],
            "speedup_vs_reference_cpu": ref["cpu_time_s"] / r["cpu_time_s"],
            "model_fallbacks": r.get("model_fallbacks"),
        }
    out["reference"] = {
        "success_rate": float(np.mean([e["success"] for e in ref["episodes"]])),
        "final_error_deg_p95": float(
            np.percentile([e["final_error_deg"] for e in ref["episodes"]], 95)
        ),
        "gimbal_drift_deg_median": float(
            np.median([e["final_gimbal_drift_deg"] for e in ref["episodes"]])
        ),
        "wall_time_s": ref["wall_time_s"],
        "cpu_time_s": ref["cpu_time_s"],
    }
    return out


def _stats(a: np.ndarray) -> dict[str, float]:
    a = np.asarray(a, float)
    a = a[np.isfinite(a)]
    if a.size == 0:
        return {"n": 0}
    return {"n": int(a.size), "median": float(np.median(a)), "min": float(np.min(a)),
            "p05": float(np.percentile(a, 5)), "p95": float(np.percentile(a, 95)),
            "max": float(np.max(a))}  # fmt: skip


def _evaluate(args: argparse.Namespace) -> int:
    from cmg_gym.io import write_json, write_text

    model = PlanModel.load(args.model)
    seeds = list(range(args.seed, args.seed + args.episodes))
    report: dict[str, Any] = {
        "machine": f"{platform.machine()}, {__import__('os').cpu_count()} cores ({args.machine_note})",
        "date_utc": _now(),
        "command": "python -m training.learning.planner " + " ".join(sys.argv[1:]),
        "scenario": args.scenario,
        "seeds": [seeds[0], seeds[-1]],
        "model": str(args.model),
        "model_training": model.meta.get("training", {}).get("dataset_digest"),
    }
    from baselines.campaign import one_blas_thread

    with one_blas_thread():
        report["plans"] = plan_comparison(seeds, args.scenario, model, args.optimizer_cache)
    if args.plans_only:
        write_json(args.json, report)
        return 0
    report["closed_loop"] = [
        _closed_loop(name, args.scenario, args.episodes, args.seed, model) for name in CLOSED_LOOP
    ]
    report["one_at_a_time"] = one_at_a_time(args.scenario, args.single, args.seed, model)
    report["summary"] = summarize(report)
    write_json(args.json, report)
    print(json.dumps(report["summary"], indent=2))
    if args.markdown:
        write_text(args.markdown, markdown(report))
    return 0


def markdown(report: dict[str, Any]) -> str:
    """A short Markdown section of the evaluation's summary."""
    s = report["summary"]
    lines = [
        f"Held-out `{report['scenario']}` slews, env seeds {report['seeds'][0]}-{report['seeds'][1]}; "
        f"{report['machine']}; {report['date_utc']}.",
        "",
        "| | success | final error p95 (deg) | drift median (deg) | closed-loop min m / reference's (median, worst) | CPU time (s) | wall time (s) |",
        "|---|---|---|---|---|---|---|",
    ]
    for name in ("reference",) + CLOSED_LOOP[1:]:
        r = s[name]
        ratio = r.get("closed_loop_min_m_ratio_to_reference", {})
        rr = f"{ratio['median']:.3f}, {ratio['min']:.3f}" if ratio else "1, 1"
        lines.append(
            f"| `{name}` | {100 * r['success_rate']:.0f}% | {r['final_error_deg_p95']:.2e} | "
            f"{r['gimbal_drift_deg_median']:.2e} | {rr} | {r['cpu_time_s']:.1f} | "
            f"{r['wall_time_s']:.1f} |"
        )
    lines += [
        "",
        "| plan | min m / reference planner's (median, worst) | min m / 32-start optimizer's (median, worst) | planning CPU time median (s) |",
        "|---|---|---|---|",
    ]
    for name in ("learned", "learned_polished"):
        a = s[f"{name}_plan_min_m_ratio_to_reference"]
        b = s[f"{name}_plan_min_m_ratio_to_multistart"]
        lines.append(
            f"| {name.replace('_', ' ')} | {a['median']:.3f}, {a['min']:.3f} | {b['median']:.3f}, "
            f"{b['min']:.3f} | {s[f'{name}_plan_time_s']['median']:.4f} |"
        )
    lines.append(
        f"| reference planner (4 starts) | 1, 1 | | {s['reference_plan_time_s']['median']:.3f} |"
    )
    lines.append(
        f"| multi-start (32 starts) | | 1, 1 | {s['multistart_plan_time_s']['median']:.3f} |"
    )
    lines.append("")
    lines.append(
        f"Network forward pass: median {1e6 * s['learned_inference_s']['median']:.0f} us per slew."
    )
    single = report.get("one_at_a_time", {})
    if single.get("episodes"):
        lines.append(
            f"One episode at a time ({single['episodes']} episodes, CPU s per episode, median): "
            f"`reference_replan` {single['reference_replan']['median']:.2f}, `learned_plan` "
            f"{single['learned_plan']['median']:.2f} ({single['speedup_median']:.1f}x)."
        )
    return "\n".join(lines) + "\n"


def build_parser() -> argparse.ArgumentParser:
    """``python -m training.learning.planner {train,evaluate}``."""
    p = argparse.ArgumentParser(
        prog="python -m training.learning.planner", description=__doc__.splitlines()[0]
    )
    sub = p.add_subparsers(dest="command", required=True)
    t = sub.add_parser("train", help="fit the model on plan datasets")
    t.add_argument("--data", nargs="+", type=Path, required=True, help="plans.npz files")
    t.add_argument("--out", type=Path, default=Path("baselines/data/learned_plan.json"))
    t.add_argument("--hidden", type=int, nargs="+", default=[128, 128])
    t.add_argument("--epochs", type=int, default=3000)
    t.add_argument("--batch", type=int, default=256)
    t.add_argument("--learning-rate", type=float, default=3e-3)
    t.add_argument("--weight-decay", type=float, default=0.0)
    t.add_argument("--seed", type=int, default=0)
    t.add_argument(
        "--attitude-weight", type=float, default=0.0,
        help="weight of the linearized final-attitude miss in the loss (0: parameters only)",
    )  # fmt: skip
    t.set_defaults(func=_train)
    e = sub.add_parser("evaluate", help="held-out plans and closed-loop episodes")
    e.add_argument("--model", type=Path, default=Path("baselines/data/learned_plan.json"))
    e.add_argument("--scenario", default="random")
    e.add_argument("--episodes", type=int, default=50)
    e.add_argument("--seed", type=int, default=7_000_000)
    e.add_argument("--json", type=Path, required=True)
    e.add_argument("--markdown", type=Path, default=None)
    e.add_argument(
        "--optimizer-cache", type=Path, default=None,
        help="JSON of the optimizers' per-slew rows (model-independent): reused if present",
    )  # fmt: skip
    e.add_argument("--plans-only", action="store_true", help="skip the closed-loop episodes")
    e.add_argument("--single", type=int, default=5, help="episodes also run one at a time")
    e.add_argument("--machine-note", default="shared with other jobs at the time")
    e.set_defaults(func=_evaluate)
    return p


if __name__ == "__main__":
    args = build_parser().parse_args()
    try:
        sys.exit(args.func(args))
    except (ValueError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(2)

"""``cmg-gym bench``: env throughput against Gymnasium references measured in the same run.

Every env id (CMGSlew-v0, CMGSlew-v1, and those of other packages, e.g. CMGSteering-v0)
on the ``paper`` and ``random`` scenarios, resets included:

* single env: steps/s of ``gymnasium.make(env_id)`` (default wrappers) against
  ``gymnasium.make("Pendulum-v1")``;
* batched env: env-steps/s of ``make_vec(env_id, num_envs=N)`` against Gymnasium's
  ``CartPoleVectorEnv`` at the same N, for N = 1, 64, 1024, over whole episodes (each
  timed run is a whole number of episodes plus their autoreset steps, since every
  sub-env starts together and the episodes have a fixed length);
* reset: the time of ``reset()`` of 1024 sub-envs (new episodes drawn from their
  generators, as an autoreset draws them; the seeding of 1024 generators, done once, is
  not counted).

The targets (:data:`ENVS`, and each plugin's) are printed with each ratio. Both sides
take random actions drawn beforehand. Each figure is the best of ``repeats`` timed runs
after a warm-up (which also triggers numba's compilation or cache load), so a busy
machine biases both sides alike rather than whichever ran during a spike; the references
are measured at the start and again at the end, and the better run kept. Other packages
add env ids through the ``cmg_gym.bench_envs`` entry-point group (a list of
:class:`BenchEnv`; loading it registers the ids) and further figures through
``cmg_gym.benchmarks``.

The extended kernel (issue 27: mounting misalignment, gimbal inertia with a motor) is
measured against the nominal env and against task features of the same kind
(:data:`EXTENDED_KERNEL`, ``extended_kernel`` in the JSON).

The JSON keeps the keys of earlier releases: ``single_env`` and ``batched_env`` are
CMGSlew-v0 on the paper's slew; ``envs`` and ``resets`` hold every row.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib.metadata import entry_points
from typing import Any

import gymnasium as gym

BATCH_SIZES = (1, 64, 1024)
SCENARIOS = ("paper", "random")
RESET_NUM_ENVS = 1024


@dataclass(frozen=True)
class BenchEnv:
    """An env id to measure, with its targets by scenario: ratios of the single env to
    Pendulum-v1 and of the batched env at N = 1024 to CartPoleVectorEnv, and the largest
    reset time of 1024 sub-envs (ms)."""

    env_id: str
    single_target: dict[str, float] = field(default_factory=dict)
    batched_target: dict[str, float] = field(default_factory=dict)
    reset_target_ms: dict[str, float] = field(default_factory=dict)


ENVS = (
    BenchEnv("CMGSlew-v0", {"paper": 1.5}, {"paper": 0.8}, {"random": 20.0}),
    BenchEnv("CMGSlew-v1", {"random": 1.0}, {"random": 0.5}, {"random": 20.0}),
)
"""cmg_gym's own env ids and their throughput targets."""

SINGLE_TARGET = ENVS[0].single_target["paper"]
BATCHED_TARGET = ENVS[0].batched_target["paper"]


def _best_rate(run: Callable[[int], None], steps: int, repeats: int, per_step: int = 1,
               warmup: int | None = None) -> float:  # fmt: skip
    run(max(steps // 10, 10) if warmup is None else warmup)
    best = 0.0
    for _ in range(repeats):
        t0 = time.perf_counter()
        run(steps)
        best = max(best, steps * per_step / (time.perf_counter() - t0))
    return best


def single_env_rate(env_id: str, steps: int, repeats: int, seed: int = 0, **kwargs: Any) -> float:
    """Steps per second of ``gymnasium.make(env_id, **kwargs)`` with random actions, resets
    included."""
    env = gym.make(env_id, **kwargs)
    env.reset(seed=seed)
    env.action_space.seed(seed)
    actions = [env.action_space.sample() for _ in range(1000)]

    def run(n: int) -> None:
        for i in range(n):
            _, _, terminated, truncated, _ = env.step(actions[i % 1000])
            if terminated or truncated:
                env.reset()

    rate = _best_rate(run, steps, repeats)
    env.close()
    return rate


def vector_env_rate(
    make: Callable[[], Any], num_envs: int, steps: int, repeats: int, warmup: int | None = None
) -> float:
    """Env-steps per second of a Gymnasium vector env (autoreset inside), random actions;
    ``warmup`` steps first (default a tenth of ``steps``)."""
    envs = make()
    envs.reset(seed=0)
    envs.action_space.seed(0)
    actions = [envs.action_space.sample() for _ in range(64)]

    def run(n: int) -> None:
        for i in range(n):
            envs.step(actions[i % 64])

    rate = _best_rate(run, steps, repeats, per_step=num_envs, warmup=warmup)
    envs.close()
    return rate


def reset_time_ms(make: Callable[[], Any], repeats: int) -> float:
    """Best wall time (ms) of ``reset()`` of a vector env after a first seeded reset."""
    envs = make()
    envs.reset(seed=0)
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        envs.reset()
        best = min(best, time.perf_counter() - t0)
    envs.close()
    return 1e3 * best


EXTENDED_KERNEL = {
    "misalignment": {"model_uncertainty": {"misalignment_deg": 1.0}},
    "gimbal_inertia": {"actuator": {"gimbal_inertia": 0.5, "max_gimbal_torque": 15.0}},
    "both": {"model_uncertainty": {"misalignment_deg": 1.0},
             "actuator": {"gimbal_inertia": 0.5, "max_gimbal_torque": 15.0}},
}  # fmt: skip
"""The extended kernel's configurations (issue 27): CMGSlew-v0 on the paper's slew with
mounting misalignment, gimbal inertia with a saturating motor, and both."""

EXTENDED_BASELINES = {
    "nominal": {},
    "task_features": {"model_uncertainty": {"inertia": 0.1}, "actuator": {"lag_time_constant": 0.3}},
}  # fmt: skip
"""What they are measured against: the nominal env, and the env with task features of the
same kind (drawn model, actuator), which takes the same path through the task features."""

EXTENDED_TARGET = 0.3
"""Misalignment and gimbal inertia may add at most 30% to the step time (issue 27)."""


def extended_kernel_rows(steps: int, repeats: int) -> list[dict[str, Any]]:
    """Single-env and batched (N = 1024) step rates of :data:`EXTENDED_KERNEL` against
    :data:`EXTENDED_BASELINES`, measured in turn in this run; ``added`` is the step time
    added over each baseline (a fraction)."""
    configs = {**EXTENDED_BASELINES, **EXTENDED_KERNEL}
    n = 1024
    rates: dict[str, dict[str, float]] = {}
    for name, kwargs in configs.items():
        rates[name] = {
            "single": single_env_rate("CMGSlew-v0", steps, repeats, **kwargs),
            "batched": vector_env_rate(
                lambda kwargs=kwargs: gym.make_vec("CMGSlew-v0", num_envs=n, **kwargs),
                n, max(20, steps // 128), repeats,
            ),
        }  # fmt: skip
    rows = []
    for name in EXTENDED_KERNEL:
        for mode in ("single", "batched"):
            row: dict[str, Any] = {"config": name, "mode": mode, "num_envs": 1 if mode == "single"
                                   else n, "env_steps_per_s": rates[name][mode]}  # fmt: skip
            for base in EXTENDED_BASELINES:
                row[f"added_over_{base}"] = rates[base][mode] / rates[name][mode] - 1.0
            row["target_added"] = EXTENDED_TARGET
            row["met"] = row["added_over_task_features"] <= EXTENDED_TARGET
            rows.append(row)
    return rows


def bench_envs() -> list[BenchEnv]:
    """:data:`ENVS` and the env ids that plugins add (``cmg_gym.bench_envs``)."""
    out = list(ENVS)
    for ep in sorted(entry_points(group="cmg_gym.bench_envs"), key=lambda e: e.name):
        try:
            out.extend(ep.load())
        except ModuleNotFoundError:  # the plugin's package is not installed
            continue
    return out


def _episode_steps(env_id: str, scenario: str) -> int:
    """Steps of one episode and its autoreset step (every sub-env starts together)."""
    env = gym.make(env_id, scenario=scenario)
    steps = env.unwrapped.config.max_steps + 1
    env.close()
    return steps


def _row(env_id: str, scenario: str, mode: str, n: int, rate: float, reference: str,
         ref_rate: float, target: float | None) -> dict[str, Any]:  # fmt: skip
    row = {
        "env_id": env_id, "scenario": scenario, "mode": mode, "num_envs": n,
        "env_steps_per_s": rate, "reference": reference, "reference_env_steps_per_s": ref_rate,
        "ratio": rate / ref_rate,
    }  # fmt: skip
    if target is not None:
        row["target_ratio"] = target
        row["met"] = row["ratio"] >= target
    return row


def _reference_rates(steps: int, repeats: int, quick: bool) -> dict[int, float]:
    """Pendulum-v1's steps/s (key 0) and CartPoleVectorEnv's env-steps/s at each N."""
    from gymnasium.envs.classic_control.cartpole import CartPoleVectorEnv

    rates = {0: single_env_rate("Pendulum-v1", steps, repeats)}
    for n in BATCH_SIZES:
        vsteps = max(20, (steps // 4 if quick else steps) // max(1, n // 8))
        rates[n] = vector_env_rate(lambda n=n: CartPoleVectorEnv(num_envs=n), n, vsteps, repeats)
    return rates


def _env_figures(env_id: str, scenario: str, steps: int, repeats: int, quick: bool) -> dict:
    """One env id on one scenario: single-env steps/s (key ``"single"``), batched
    env-steps/s at each N over whole episodes, and the reset time (ms, key ``"reset"``)."""

    def make(n: int) -> Callable[[], Any]:
        return lambda: gym.make_vec(env_id, num_envs=n, scenario=scenario)

    out: dict[Any, float] = {"single": single_env_rate(env_id, steps, repeats, scenario=scenario)}
    episode = _episode_steps(env_id, scenario)
    for n in BATCH_SIZES:
        episodes = 1 if quick else (4 if n < 1024 else 2)
        out[n] = vector_env_rate(make(n), n, episodes * episode, repeats, warmup=episode)
    out["reset"] = reset_time_ms(make(RESET_NUM_ENVS), repeats)
    return out


def run_benchmarks(quick: bool = False, progress: bool = True) -> dict[str, Any]:
    """Measure every figure; returns the JSON-ready result dict."""
    from tqdm import tqdm

    import cmg_gym  # noqa: F401  (registers CMGSlew-v0 and v1)

    repeats = 3
    steps = 5000 if quick else 30000
    envs = bench_envs()
    cases = [(spec.env_id, scenario) for spec in envs for scenario in SCENARIOS]
    bar = tqdm(total=len(cases) + 2, desc="bench", disable=not progress, leave=False)
    # the references are measured first and last, and their best taken, so a load that
    # comes and goes during the run does not flatter the ratios
    refs = _reference_rates(steps, repeats, quick)
    bar.update()
    figures = {}
    for env_id, scenario in cases:
        figures[env_id, scenario] = _env_figures(env_id, scenario, steps, repeats, quick)
        bar.update()
    extended = extended_kernel_rows(steps, repeats)
    for n, rate in _reference_rates(steps, repeats, quick).items():
        refs[n] = max(refs[n], rate)
    bar.close()

    rows, resets = [], []
    for spec in envs:
        for scenario in SCENARIOS:
            e = spec.env_id
            f = figures[e, scenario]
            rows.append(_row(e, scenario, "single", 1, f["single"], "Pendulum-v1", refs[0],
                             spec.single_target.get(scenario)))  # fmt: skip
            for n in BATCH_SIZES:
                target = spec.batched_target.get(scenario) if n == 1024 else None
                rows.append(_row(e, scenario, "batched", n, f[n], "CartPoleVectorEnv", refs[n],
                                 target))  # fmt: skip
            reset = {"env_id": e, "scenario": scenario, "num_envs": RESET_NUM_ENVS,
                     "reset_ms": f["reset"]}  # fmt: skip
            if scenario in spec.reset_target_ms:
                reset["target_ms"] = spec.reset_target_ms[scenario]
                reset["met"] = reset["reset_ms"] <= reset["target_ms"]
            resets.append(reset)

    v0 = figures["CMGSlew-v0", "paper"]
    result: dict[str, Any] = {
        "threads": _thread_info(),
        "single_env": {
            "cmg_steps_per_s": v0["single"],
            "pendulum_steps_per_s": refs[0],
            "ratio": v0["single"] / refs[0],
            "target_ratio": SINGLE_TARGET,
        },
        "batched_env": [
            {
                "num_envs": n,
                "cmg_env_steps_per_s": v0[n],
                "cartpole_env_steps_per_s": refs[n],
                "ratio": v0[n] / refs[n],
                **({"target_ratio": BATCHED_TARGET} if n == 1024 else {}),
            }
            for n in BATCH_SIZES
        ],
        "envs": rows,
        "resets": resets,
        "extended_kernel": extended,
        "extra": [],
    }
    for ep in sorted(entry_points(group="cmg_gym.benchmarks"), key=lambda e: e.name):
        try:
            extra = ep.load()()
        except ModuleNotFoundError as exc:
            result["extra"].append({"key": ep.name, "label": f"unavailable: {exc}", "met": None})
            continue
        result["extra"].extend(extra)
    return result


def _thread_info() -> dict[str, Any]:
    """numba's thread count and layer: the batched figures from N = 256 up depend on them."""
    import numba

    try:
        layer = numba.threading_layer()
    except ValueError:  # no parallel kernel has run yet
        layer = None
    from cmg_gym.kernel import PARALLEL_MIN_BATCH

    return {
        "numba_threads": numba.get_num_threads(),
        "threading_layer": layer,
        "threaded_from_num_envs": PARALLEL_MIN_BATCH,
    }


def _threads_label(result: dict[str, Any]) -> str:
    t = result.get("threads") or {}
    layer = t.get("threading_layer")
    where = t.get("threaded_from_num_envs", "?")
    return f"{t.get('numba_threads', '?')}{f' ({layer})' if layer else ''} from N = {where}"


def _met(ok: bool) -> str:
    return "met" if ok else "NOT met"


def format_report(result: dict[str, Any]) -> str:
    """The human summary printed by ``cmg-gym bench``."""
    lines = [f"kernel threads: {_threads_label(result)}"]
    rows = result.get("envs", [])
    if rows:
        lines += [
            "env throughput, resets included (single: gymnasium.make vs Pendulum-v1; "
            "batched: make_vec vs CartPoleVectorEnv at the same N)",
            f"  {'env':<15} {'scenario':<8} {'N':>6} {'env-steps/s':>13} {'reference':>13} "
            f"{'ratio':>7}",
        ]
        for r in rows:
            n = "single" if r["mode"] == "single" else str(r["num_envs"])
            target = ""
            if "target_ratio" in r:
                target = f"   (target >= {r['target_ratio']:g}x: {_met(r['met'])})"
            lines.append(
                f"  {r['env_id']:<15} {r['scenario']:<8} {n:>6} {r['env_steps_per_s']:>13,.0f} "
                f"{r['reference_env_steps_per_s']:>13,.0f} {r['ratio']:>6.2f}x{target}"
            )
    if result.get("resets"):
        lines.append("reset of N sub-envs (new episodes from their generators)")
        for r in result["resets"]:
            target = ""
            if "target_ms" in r:
                target = f"   (target <= {r['target_ms']:g} ms: {_met(r['met'])})"
            lines.append(
                f"  {r['env_id']:<15} {r['scenario']:<8} {r['num_envs']:>6} "
                f"{r['reset_ms']:>10.1f} ms{target}"
            )
    s = result["single_env"]
    lines += [
        "CMGSlew-v0, paper: single env (gymnasium.make, default wrappers)",
        f"  CMGSlew-v0   {s['cmg_steps_per_s']:>12,.0f} steps/s",
        f"  Pendulum-v1  {s['pendulum_steps_per_s']:>12,.0f} steps/s",
        f"  ratio        {s['ratio']:>12.2f}x   (target >= {s['target_ratio']:g}x: "
        f"{_met(s['ratio'] >= s['target_ratio'])})",
        "CMGSlew-v0, paper: batched env (make_vec) vs Gymnasium's CartPoleVectorEnv, env-steps/s",
        f"  {'N':>5} {'CMGSlew-v0':>14} {'CartPole':>14} {'ratio':>7}",
    ]
    for b in result["batched_env"]:
        target = ""
        if "target_ratio" in b:
            target = (
                f"   (target >= {b['target_ratio']:g}x: {_met(b['ratio'] >= b['target_ratio'])})"
            )
        lines.append(
            f"  {b['num_envs']:>5} {b['cmg_env_steps_per_s']:>14,.0f} "
            f"{b['cartpole_env_steps_per_s']:>14,.0f} {b['ratio']:>6.2f}x{target}"
        )
    if result.get("extended_kernel"):
        lines.append(
            "CMGSlew-v0, paper: misalignment and gimbal inertia, step time added over the nominal "
            "env and over task features of the same kind"
        )
        for r in result["extended_kernel"]:
            n = "single" if r["mode"] == "single" else str(r["num_envs"])
            lines.append(
                f"  {r['config']:<15} {n:>6} {r['env_steps_per_s']:>13,.0f} "
                f"{r['added_over_nominal']:>+7.0%} {r['added_over_task_features']:>+7.0%}"
                f"   (target <= +{r['target_added']:.0%}: {_met(r['met'])})"
            )
    if result["extra"]:
        lines.append("controllers")
        for e in result["extra"]:
            if e.get("met") is None:
                lines.append(f"  {e['key']}: {e['label']}")
                continue
            lines.append(
                f"  {e['label']:<48} {e['value']:>10.4g} {e.get('unit', '')}"
                f"   (target {e['target']}: {_met(e['met'])})"
            )
    return "\n".join(lines)


def _main(args: argparse.Namespace) -> int:
    from cmg_gym.io import write_json

    result = run_benchmarks(quick=args.quick, progress=not args.no_progress)
    print(format_report(result))
    if args.json:
        write_json(args.json, result)
        print(f"wrote {args.json}")
    return 0


def register(subparsers: Any) -> None:
    """Add ``cmg-gym bench`` to the command."""
    p = subparsers.add_parser("bench", help="measure env throughput against Gymnasium references")
    p.add_argument("--json", metavar="PATH", help="also write the figures as JSON")
    p.add_argument("--quick", action="store_true", help="fewer steps (noisier, ~1 min)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_main)

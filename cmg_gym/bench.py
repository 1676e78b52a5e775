"""``cmg-gym bench``: env throughput against Gymnasium references measured in the same run.

* single env: steps/s of ``gymnasium.make("CMGSlew-v0")`` (default wrappers) against
  ``gymnasium.make("Pendulum-v1")``; target ratio >= 1.0;
* batched env: env-steps/s of ``make_vec("CMGSlew-v0", num_envs=N)`` against Gymnasium's
  ``CartPoleVectorEnv`` at the same N, for N = 1, 64, 1024; target ratio >= 0.5 at 1024.

Both sides take random actions drawn beforehand and include their episode resets.
Each figure is the best of ``repeats`` timed runs after a warm-up (which also
triggers numba's compilation or cache load), so a busy machine biases both sides
alike rather than whichever ran during a spike. Other packages add benchmarks
through the ``cmg_gym.benchmarks`` entry-point group.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from importlib.metadata import entry_points
from typing import Any

import gymnasium as gym

SINGLE_TARGET = 1.0
BATCHED_TARGET = 0.5
BATCH_SIZES = (1, 64, 1024)


def _best_rate(run: Callable[[int], None], steps: int, repeats: int, per_step: int = 1) -> float:
    run(max(steps // 10, 10))
    best = 0.0
    for _ in range(repeats):
        t0 = time.perf_counter()
        run(steps)
        best = max(best, steps * per_step / (time.perf_counter() - t0))
    return best


def single_env_rate(env_id: str, steps: int, repeats: int, seed: int = 0) -> float:
    """Steps per second of ``gymnasium.make(env_id)`` with random actions, resets included."""
    env = gym.make(env_id)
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


def vector_env_rate(make: Callable[[], Any], num_envs: int, steps: int, repeats: int) -> float:
    """Env-steps per second of a Gymnasium vector env (autoreset inside), random actions."""
    envs = make()
    envs.reset(seed=0)
    envs.action_space.seed(0)
    actions = [envs.action_space.sample() for _ in range(64)]

    def run(n: int) -> None:
        for i in range(n):
            envs.step(actions[i % 64])

    rate = _best_rate(run, steps, repeats, per_step=num_envs)
    envs.close()
    return rate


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


def run_benchmarks(quick: bool = False, progress: bool = True) -> dict[str, Any]:
    """Measure every figure; returns the JSON-ready result dict."""
    from gymnasium.envs.classic_control.cartpole import CartPoleVectorEnv
    from tqdm import tqdm

    import cmg_gym  # noqa: F401  (registers CMGSlew-v0)

    repeats = 3
    steps = 5000 if quick else 30000
    tasks: list[tuple[str, Callable[[], float]]] = [
        ("pendulum", lambda: single_env_rate("Pendulum-v1", steps, repeats)),
        ("cmg_single", lambda: single_env_rate("CMGSlew-v0", steps, repeats)),
    ]
    for n in BATCH_SIZES:
        vsteps = max(20, (steps // 4 if quick else steps) // max(1, n // 8))
        tasks.append(
            (
                f"cartpole_vec_{n}",
                lambda n=n, s=vsteps: vector_env_rate(
                    lambda: CartPoleVectorEnv(num_envs=n), n, s, repeats
                ),
            )
        )
        tasks.append(
            (
                f"cmg_vec_{n}",
                lambda n=n, s=vsteps: vector_env_rate(
                    lambda: gym.make_vec("CMGSlew-v0", num_envs=n), n, s, repeats
                ),
            )
        )
    rates: dict[str, float] = {}
    for name, task in tqdm(tasks, desc="bench", disable=not progress, leave=False):
        rates[name] = task()

    result: dict[str, Any] = {
        "threads": _thread_info(),
        "single_env": {
            "cmg_steps_per_s": rates["cmg_single"],
            "pendulum_steps_per_s": rates["pendulum"],
            "ratio": rates["cmg_single"] / rates["pendulum"],
            "target_ratio": SINGLE_TARGET,
        },
        "batched_env": [
            {
                "num_envs": n,
                "cmg_env_steps_per_s": rates[f"cmg_vec_{n}"],
                "cartpole_env_steps_per_s": rates[f"cartpole_vec_{n}"],
                "ratio": rates[f"cmg_vec_{n}"] / rates[f"cartpole_vec_{n}"],
                **({"target_ratio": BATCHED_TARGET} if n == 1024 else {}),
            }
            for n in BATCH_SIZES
        ],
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


def _threads_label(result: dict[str, Any]) -> str:
    t = result.get("threads") or {}
    layer = t.get("threading_layer")
    where = t.get("threaded_from_num_envs", "?")
    return f"{t.get('numba_threads', '?')}{f' ({layer})' if layer else ''} from N = {where}"


def format_report(result: dict[str, Any]) -> str:
    """The human summary printed by ``cmg-gym bench``."""
    s = result["single_env"]
    lines = [
        "single env (gymnasium.make, default wrappers)",
        f"  CMGSlew-v0   {s['cmg_steps_per_s']:>12,.0f} steps/s",
        f"  Pendulum-v1  {s['pendulum_steps_per_s']:>12,.0f} steps/s",
        f"  ratio        {s['ratio']:>12.2f}x   (target >= {SINGLE_TARGET:.1f}x: "
        f"{'met' if s['ratio'] >= SINGLE_TARGET else 'NOT met'})",
        "batched env (make_vec) vs Gymnasium's CartPoleVectorEnv, env-steps/s "
        f"(kernel threads: {_threads_label(result)})",
        f"  {'N':>5} {'CMGSlew-v0':>14} {'CartPole':>14} {'ratio':>7}",
    ]
    for b in result["batched_env"]:
        target = ""
        if "target_ratio" in b:
            met = "met" if b["ratio"] >= b["target_ratio"] else "NOT met"
            target = f"   (target >= {b['target_ratio']:.1f}x: {met})"
        lines.append(
            f"  {b['num_envs']:>5} {b['cmg_env_steps_per_s']:>14,.0f} "
            f"{b['cartpole_env_steps_per_s']:>14,.0f} {b['ratio']:>6.2f}x{target}"
        )
    if result["extra"]:
        lines.append("controllers")
        for e in result["extra"]:
            if e.get("met") is None:
                lines.append(f"  {e['key']}: {e['label']}")
                continue
            lines.append(
                f"  {e['label']:<48} {e['value']:>10.4g} {e.get('unit', '')}"
                f"   (target {e['target']}: {'met' if e['met'] else 'NOT met'})"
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
    p.add_argument("--quick", action="store_true", help="fewer steps (noisier, ~10 s)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_main)

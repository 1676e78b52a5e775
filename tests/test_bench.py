"""``cmg-gym bench``: its measuring helpers run and its report states each target honestly."""

from __future__ import annotations

import copy

from gymnasium.envs.classic_control.cartpole import CartPoleVectorEnv

import cmg_gym  # noqa: F401  (registers CMGSlew-v0)
from cmg_gym import bench


def test_rates_are_measured_for_both_sides() -> None:
    assert bench.single_env_rate("CMGSlew-v0", steps=300, repeats=1) > 0
    assert bench.single_env_rate("CMGSlew-v1", steps=100, repeats=1, scenario="random") > 0
    n = 8
    rate = bench.vector_env_rate(
        lambda: bench.gym.make_vec("CMGSlew-v0", num_envs=n), n, steps=50, repeats=1
    )
    ref = bench.vector_env_rate(lambda: CartPoleVectorEnv(num_envs=n), n, steps=50, repeats=1)
    assert rate > 0 and ref > 0
    ms = bench.reset_time_ms(lambda: bench.gym.make_vec("CMGSlew-v1", num_envs=n), repeats=1)
    assert ms > 0


def test_every_env_id_is_measured_with_plugins_included() -> None:
    ids = [spec.env_id for spec in bench.bench_envs()]
    # CMGSteering-v0 comes from baselines through the cmg_gym.bench_envs entry point
    assert ids == ["CMGSlew-v0", "CMGSlew-v1", "CMGSteering-v0"]
    steering = bench.bench_envs()[2]
    assert steering.single_target == {"random": 0.5}
    assert steering.batched_target == {"random": 0.25}


def _row(env_id: str, mode: str, n: int, ratio: float, target: float | None) -> dict:
    row = {"env_id": env_id, "scenario": "random", "mode": mode, "num_envs": n,
           "env_steps_per_s": 100.0 * ratio, "reference": "Pendulum-v1",
           "reference_env_steps_per_s": 100.0, "ratio": ratio}  # fmt: skip
    if target is not None:
        row.update(target_ratio=target, met=ratio >= target)
    return row


RESULT = {
    "threads": {"numba_threads": 2, "threading_layer": "omp", "threaded_from_num_envs": 256},
    "single_env": {
        "cmg_steps_per_s": 160.0,
        "pendulum_steps_per_s": 100.0,
        "ratio": 1.6,
        "target_ratio": 1.5,
    },
    "batched_env": [
        {
            "num_envs": 1024,
            "cmg_env_steps_per_s": 40.0,
            "cartpole_env_steps_per_s": 100.0,
            "ratio": 0.4,
            "target_ratio": 0.8,
        }
    ],
    "envs": [
        _row("CMGSlew-v1", "single", 1, 1.2, 1.0),
        _row("CMGSteering-v0", "batched", 1024, 0.2, 0.25),
        _row("CMGSteering-v0", "batched", 64, 0.9, None),
    ],
    "resets": [
        {
            "env_id": "CMGSlew-v1",
            "scenario": "random",
            "num_envs": 1024,
            "reset_ms": 12.5,
            "target_ms": 20.0,
            "met": True,
        },  # fmt: skip
        {"env_id": "CMGSlew-v1", "scenario": "paper", "num_envs": 1024, "reset_ms": 3.0},
    ],
    "extra": [],
}


def test_report_marks_each_target_met_or_not() -> None:
    text = bench.format_report(RESULT)
    assert "1.60x   (target >= 1.5x: met)" in text
    assert "0.40x   (target >= 0.8x: NOT met)" in text
    assert "kernel threads: 2 (omp) from N = 256" in text
    lines = text.splitlines()
    v1 = next(x for x in lines if x.strip().startswith("CMGSlew-v1") and "single" in x)
    assert v1.endswith("1.20x   (target >= 1x: met)")
    steer = [x for x in lines if x.strip().startswith("CMGSteering-v0")]
    assert steer[0].endswith("0.20x   (target >= 0.25x: NOT met)")
    assert steer[1].endswith("0.90x")  # no target at N = 64
    assert "12.5 ms   (target <= 20 ms: met)" in text
    assert any(x.endswith("3.0 ms") for x in lines)
    flipped = copy.deepcopy(RESULT)
    flipped["single_env"]["ratio"] = 1.4
    flipped["batched_env"][0]["ratio"] = 0.9
    text = bench.format_report(flipped)
    assert "1.40x   (target >= 1.5x: NOT met)" in text
    assert "0.90x   (target >= 0.8x: met)" in text


def test_extended_kernel_rows_are_measured_and_reported_against_their_target() -> None:
    rows = bench.extended_kernel_rows(steps=200, repeats=1)
    assert [(r["config"], r["mode"]) for r in rows] == [
        (c, m) for c in bench.EXTENDED_KERNEL for m in ("single", "batched")
    ]
    for r in rows:
        assert r["env_steps_per_s"] > 0 and r["added_over_nominal"] > -1.0
        assert r["met"] == (r["added_over_task_features"] <= bench.EXTENDED_TARGET)
    result = copy.deepcopy(RESULT)
    result["extended_kernel"] = [
        {"config": "both", "mode": "single", "num_envs": 1, "env_steps_per_s": 5e4,
         "added_over_nominal": 1.2, "added_over_task_features": 0.1, "target_added": 0.3,
         "met": True},
        {"config": "both", "mode": "batched", "num_envs": 1024, "env_steps_per_s": 3e5,
         "added_over_nominal": 9.0, "added_over_task_features": 7.5, "target_added": 0.3,
         "met": False},
    ]  # fmt: skip
    lines = bench.format_report(result).splitlines()
    both = [x for x in lines if x.strip().startswith("both")]
    assert both[0].endswith("+120%    +10%   (target <= +30%: met)")
    assert both[1].endswith("+900%   +750%   (target <= +30%: NOT met)")

"""The minimum-time planner (issue 27): its plans checked by independent integration
(scipy's adaptive RK45 of Eqs. 12/14, not the plan's RK4) and by replay in the env.

Run time: the fast tests solve the paper's slew on a coarse grid (24 intervals of
~1.4 s, no coarse stage), a few seconds each; the default 100-interval grid of the
targets is in the ``slow`` tests.
"""

from __future__ import annotations

import math
import sys
from dataclasses import replace

import numpy as np
import pytest
from scipy.integrate import solve_ivp

pytest.importorskip("casadi")

from baselines.min_time import (  # noqa: E402
    MinTimeProblem,
    MinTimeSolution,
    max_margin,
    measure_upper_bound,
    min_time,
    replay,
)
from cmg_gym import physics  # noqa: E402
from cmg_gym.params import CMGCluster  # noqa: E402

COARSE = {"intervals": 24, "substeps": 6, "check_points": 4}


@pytest.fixture(scope="module")
def plans() -> dict[float, MinTimeSolution]:
    """The paper's slew in least time for m >= 0.5, 0.3 and 0.1 on the coarse grid,
    solved tight to loose, each from the tighter plan (feasible for the looser bound)."""
    # the tightest by the frontier search (the direct solve's start, the paper's plan,
    # is too far from m >= 0.5), the looser ones directly
    out = {0.5: min_time(MinTimeProblem.paper(min_measure=0.5, **COARSE), method="frontier")}
    for tighter, m in ((0.5, 0.3), (0.3, 0.1)):
        problem = MinTimeProblem.paper(min_measure=m, **COARSE)
        out[m] = min_time(problem, initial=out[tighter], method="direct")
    return out


@pytest.fixture(scope="module")
def plan(plans: dict[float, MinTimeSolution]) -> MinTimeSolution:
    return plans[0.3]


def _integrate(sol: MinTimeSolution, per_interval: int = 40) -> tuple[np.ndarray, np.ndarray]:
    """Times and states ``[q, omega, sigma]`` on a fine grid: Eqs. (12) and (14) with the
    rates held over each interval, by solve_ivp interval after interval."""
    p = sol.problem
    sc = p.spacecraft

    def rhs(t: float, y: np.ndarray, u: np.ndarray) -> np.ndarray:
        q, w, sigma = y[:4], y[4:7], y[7:]
        h = physics.cmg_momentum(sigma, p.cluster)
        torque = physics.cmg_jacobian(sigma, p.cluster) @ u
        w_dot = physics.body_acceleration(w, h, torque, sc.inertia, sc.inertia_inv)
        return np.concatenate([physics.quaternion_rate(q, w), w_dot, u])

    y = np.concatenate([p.initial_attitude, p.initial_omega, p.initial_gimbal_angles])
    times, states = [], []
    for k, u in enumerate(sol.rates):
        t0, t1 = k * sol.dt, (k + 1) * sol.dt
        grid = np.linspace(t0, t1, per_interval + 1)
        out = solve_ivp(rhs, (t0, t1), y, t_eval=grid, args=(u,), rtol=1e-11, atol=1e-12)
        assert out.success
        times.append(out.t[:-1])
        states.append(out.y.T[:-1])
        y = out.y[:, -1]
    times.append([sol.final_time])
    states.append(y[None])
    return np.concatenate(times), np.concatenate(states)


def test_rates_and_margin_hold_at_and_between_nodes(plan: MinTimeSolution) -> None:
    p = plan.problem
    assert plan.diagnostics["success"]
    # the rate bound, at every interval (the rates are held in between)
    assert np.abs(plan.rates).max() <= p.rate_limit * (1.0 + 1e-12)
    t, y = _integrate(plan)
    # the gimbal angles of the independent integration are the plan's, nodes included
    np.testing.assert_allclose(y[:, 7:], plan.gimbal_angles(t), atol=1e-8)
    m = physics.singularity_measure(y[:, 7:], p.cluster.pyramid_angle)
    assert m.min() >= p.min_measure - 1e-9, f"m dips to {m.min()} between the nodes"
    # the margin binds somewhere: the plan is not slack
    assert m.min() < p.min_measure + 0.01
    # the true dynamics reach the target near rest: the RK4 grid's error is small
    q_end = y[-1, :4] / np.linalg.norm(y[-1, :4])
    assert math.degrees(physics.attitude_error_angle(q_end, p.target_attitude)) < 0.05
    assert np.linalg.norm(y[-1, 4:7]) < 1e-4


def test_replay_in_the_env_reaches_the_target_at_rest(plan: MinTimeSolution) -> None:
    for env_id in ("CMGSlew-v0", "CMGSlew-v1"):
        r = replay(plan, env_id, settle=10.0)
        assert r["steps"] == plan.rates.shape[0]
        assert r["time_s"] == pytest.approx(plan.final_time, abs=1e-9)
        assert r["attitude_error_deg"] < 0.01
        assert r["body_rate"] < 1e-4
        # at rest: holding the gimbals still keeps it there
        assert r["settled_attitude_error_deg"] < 0.01
        assert r["min_singularity_measure"] >= plan.problem.min_measure - 1e-9


def test_tightening_the_margin_never_shortens_the_time(
    plans: dict[float, MinTimeSolution],
) -> None:
    times = [plans[m].final_time for m in (0.1, 0.3, 0.5)]
    assert all(plans[m].diagnostics["success"] for m in plans)
    assert times[0] <= times[1] + 1e-6 and times[1] <= times[2] + 1e-6, times
    # the bound matters: from 0.1 to 0.5 the slew takes measurably longer
    assert times[2] > times[0] + 1.0
    for m, sol in plans.items():
        assert sol.min_singularity_measure(256) >= m - 1e-9


def test_acceleration_limit_is_the_envs(plan: MinTimeSolution) -> None:
    a = 0.5
    sol = min_time(replace(plan.problem, max_gimbal_acceleration=a), initial=plan)
    assert sol.diagnostics["success"]
    steps = np.diff(sol.rates, axis=0, prepend=0.0, append=0.0)
    assert np.abs(steps).max() <= a * sol.dt * (1.0 + 1e-9)
    assert sol.final_time > plan.final_time
    # the env's actuator applies the same limit: a plan that broke it would be altered
    r = replay(sol, "CMGSlew-v1")
    assert r["attitude_error_deg"] < 0.01 and r["body_rate"] < 1e-4


@pytest.mark.slow  # measured 276 s: the free-end plan is a poor start for a fixed end
def test_fixed_gimbal_end_returns_the_gimbals(plan: MinTimeSolution) -> None:
    sol = min_time(replace(plan.problem, final_gimbal_angles=np.zeros(4)), initial=plan)
    assert sol.diagnostics["success"]
    np.testing.assert_allclose(sol.gimbal_nodes[-1], 0.0, atol=1e-8)
    # the free end cannot be slower than the fixed one (the plan is feasible for it)
    assert sol.final_time >= plan.final_time - 1e-6


def test_max_margin_keeps_the_margin_a_min_time_plan_needs(plan: MinTimeSolution) -> None:
    t = plan.final_time + 5.0
    sol = max_margin(plan.problem, t, initial=plan)
    assert sol.diagnostics["success"]
    assert sol.final_time == t
    # at a longer time the best margin exceeds the bound the min-time plan just met
    assert sol.min_singularity_measure() > plan.problem.min_measure + 0.01
    r = replay(sol, "CMGSlew-v1")
    assert r["attitude_error_deg"] < 0.01 and r["body_rate"] < 1e-4


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"min_measure": -0.1}, "min_measure: must lie in [0, 0.933"),
        ({"min_measure": 0.95}, "min_measure: must lie in [0, 0.933"),
        ({"min_measure": float("nan")}, "min_measure: must be finite"),
        ({"min_measure": 0.5, "final_gimbal_angles": [1.2, -1.2, 1.2, -1.2]}, "final gimbal"),
        ({"rate_limit": -1.0}, "rate_limit: must lie in (0, 2]"),
        ({"rate_limit": 3.0}, "rate_limit: must lie in (0, 2]"),
        ({"max_gimbal_acceleration": 0.0}, "max_gimbal_acceleration: must be > 0"),
        ({"max_gimbal_acceleration": float("nan")}, "max_gimbal_acceleration: must be finite"),
        ({"intervals": 2}, "intervals: must be an integer >= 4"),
        ({"final_time_bounds": (10.0, 5.0)}, "final_time_bounds: need 0 < low < high"),
    ],
)
def test_bad_input_is_refused_with_one_line(kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError) as err:
        MinTimeProblem.paper(**kwargs)
    assert message in str(err.value)
    assert "\n" not in str(err.value)


def test_max_margin_refuses_a_bad_time(plan: MinTimeSolution) -> None:
    for t in (0.0, -5.0, float("nan")):
        with pytest.raises(ValueError, match="final_time: must"):
            max_margin(plan.problem, t)


def test_measure_bound_is_the_clusters_largest_m() -> None:
    cluster = CMGCluster()
    bound = measure_upper_bound(cluster)
    assert bound == pytest.approx(0.933, abs=1e-3)
    rng = np.random.default_rng(1)
    m = physics.singularity_measure(rng.uniform(-np.pi, np.pi, (20000, 4)), cluster.pyramid_angle)
    assert m.max() <= bound + 1e-12


def test_solution_round_trips_through_json(plan: MinTimeSolution, tmp_path) -> None:
    path = plan.save(tmp_path / "plan.json")
    back = MinTimeSolution.load(path)
    np.testing.assert_array_equal(back.rates, plan.rates)
    np.testing.assert_array_equal(back.quaternions, plan.quaternions)
    assert back.final_time == plan.final_time


def test_missing_casadi_names_the_extra(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "casadi", None)
    with pytest.raises(ImportError, match=r"cmg-gym\[optimal\]"):
        min_time(MinTimeProblem.paper(**COARSE))


@pytest.mark.slow
def test_paper_slew_on_the_default_grid_replays_to_the_target() -> None:
    sol = min_time(MinTimeProblem.paper(min_measure=0.3))
    assert sol.diagnostics["success"]
    r = replay(sol, "CMGSlew-v1")
    assert r["attitude_error_deg"] < 0.01
    assert r["body_rate"] < 1e-4
    assert sol.min_singularity_measure(256) >= 0.3 - 1e-9


def test_min_time_policy_tracks_the_shipped_plan_on_agile() -> None:
    import gymnasium as gym

    from baselines.families import FAMILIES
    from baselines.min_time_policy import MinTimePolicy, min_time_plan

    family = FAMILIES["agile"]
    plan = min_time_plan(75.0)  # the shipped plan (baselines/data/min_time_plans): no solve
    assert plan.final_time == 75.0 and plan.rates.shape == (100, 4)
    config = family.config(75.0, "CMGSlew-v1")
    policy = MinTimePolicy.for_maneuver_time(config, 75.0)
    np.testing.assert_array_equal(policy.solution.rates, plan.rates)
    env = gym.make("CMGSlew-v1", **family.kwargs(75.0))
    obs, info = env.reset(seed=0)
    start, done, m_min = True, False, 1.0
    while not done:
        action, _ = policy.predict(obs, episode_start=np.array([start]))
        obs, _, terminated, truncated, info = env.step(action)
        start, done = False, terminated or truncated
        m_min = min(m_min, float(info["singularity_measure"]))
    env.close()
    # measured: 0.15 deg, min m 0.40 (the plan keeps 0.575; the law's corrections at
    # near-limit gimbal rates spend some of it)
    assert info["is_success"]
    assert info["attitude_error_deg"] < 0.3
    assert m_min > 0.3


def test_min_time_policy_refuses_what_it_cannot_plan(plan: MinTimeSolution) -> None:
    from baselines.families import FAMILIES
    from baselines.min_time_policy import MinTimePolicy
    from cmg_gym.config import SlewConfig

    config = FAMILIES["agile"].config(50.0, "CMGSlew-v1")
    with pytest.raises(ValueError, match="solution: planned for 3.* s, not maneuver_time = 60 s"):
        MinTimePolicy.for_maneuver_time(config, 60.0, solution=plan)
    with pytest.raises(ValueError, match="maneuver_time: must be > 0 s"):
        MinTimePolicy.for_maneuver_time(config, -1.0, solution=plan)
    with pytest.raises(ValueError, match="scenario 'random'"):
        MinTimePolicy.for_maneuver_time(SlewConfig(scenario="random"), 50.0, solution=plan)


def _optimize(argv: list[str]) -> int:
    """``cmg-gym optimize ARGV`` through its own plugin (not every installed entry
    point) with the CLI's handling of ValueError (one line, exit status 2)."""
    import argparse

    from baselines.cli_paper import register_optimize

    parser = argparse.ArgumentParser(prog="cmg-gym")
    register_optimize(parser.add_subparsers())
    args = parser.parse_args(["optimize", *argv])
    try:
        return int(args.func(args) or 0)
    except ValueError as exc:
        print(f"cmg-gym: {exc}", file=sys.stderr)
        return 2


def test_cli_optimize_min_time_writes_the_summary(tmp_path, capsys) -> None:
    import json

    args = ["--min-time", "--m-min", "0.3", "--intervals", "24", "--substeps", "6"]
    code = _optimize(
        args + ["--json", str(tmp_path / "t.json"), "--save", str(tmp_path / "s.json")]
    )
    assert code == 0
    out = capsys.readouterr().out
    assert "final time" in out and "replayed in CMGSlew-v1" in out
    summary = json.loads((tmp_path / "t.json").read_text())
    sol = MinTimeSolution.load(tmp_path / "s.json")
    assert summary["final_time_s"] == pytest.approx(sol.final_time)
    assert summary["min_singularity_measure"] >= 0.3 - 1e-9
    assert summary["replay"]["attitude_error_deg"] < 0.01
    assert summary["replay"]["body_rate"] < 1e-4
    assert summary["fixed_gimbal_end"] is False


def test_cli_optimize_min_time_refuses_bad_input(capsys) -> None:
    assert _optimize(["--min-time", "--m-min", "-0.5"]) == 2
    err = capsys.readouterr().err
    assert "min_measure: must lie in [0, 0.933" in err and err.count("\n") == 1
    assert _optimize(["--min-time", "--min-measure", "0.3"]) == 2
    assert "--min-measure: not used with --min-time" in capsys.readouterr().err
    # casadi missing: one line naming the extra, before any solve
    import builtins

    real_import = builtins.__import__

    def no_casadi(name: str, *args, **kwargs):
        if name == "casadi":
            raise ImportError("No module named 'casadi'")
        return real_import(name, *args, **kwargs)

    builtins.__import__ = no_casadi
    try:
        assert _optimize(["--min-time", "--intervals", "24"]) == 2
    finally:
        builtins.__import__ = real_import
    err = capsys.readouterr().err
    assert "cmg-gym[optimal]" in err and err.count("\n") == 1

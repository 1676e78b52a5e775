"""Open-loop command generation (Eqs. 5-8): the shipped paper plan, the one attitude
propagation and the optimizer, checked by independent propagation."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import cmg_gym  # noqa: F401  (registers CMGSlew-v0)
from baselines.open_loop import (
    COARSE_STEPS,
    PAPER_SOLUTION_FILE,
    OpenLoopProblem,
    OpenLoopSolution,
    _Transcription,
    multistart,
    optimize,
    paper_problem,
    paper_solution,
    propagate_attitude,
    refine_candidate,
)
from cmg_gym import physics
from cmg_gym.cli import main
from cmg_gym.params import Maneuver


def _propagate(sol: OpenLoopSolution, t_eval: np.ndarray) -> np.ndarray:
    """Eq. (5) with Eq. (12), integrated by scipy's adaptive RK45 (not the plan's RK4)."""
    p = sol.problem

    def rhs(t: float, q: np.ndarray) -> np.ndarray:
        h = physics.cmg_momentum(sol.gimbal_angles(t), p.cluster)
        w = physics.body_rate_from_momentum(q, p.total_momentum, h, p.spacecraft.inertia_inv)
        return physics.quaternion_rate(q, w)

    out = solve_ivp(
        rhs, (0.0, sol.final_time), p.initial_attitude, t_eval=t_eval, rtol=1e-12, atol=1e-13
    )
    assert out.success
    return out.y.T


def test_paper_plan_meets_every_boundary_condition() -> None:
    sol = paper_solution()
    p = sol.problem
    q_end = _propagate(sol, np.array([sol.final_time]))[-1]
    # final attitude = target, by independent integration
    assert physics.attitude_error_angle(q_end / np.linalg.norm(q_end), p.target_attitude) < 1e-6
    # gimbals start at 0 and return there; rest at both ends (zero rates: Eqs. 6, 7)
    np.testing.assert_allclose(sol.gimbal_angles(0.0), p.initial_gimbal_angles, atol=1e-12)
    np.testing.assert_allclose(
        sol.gimbal_angles(sol.final_time), p.initial_gimbal_angles, atol=1e-6
    )
    np.testing.assert_allclose(sol.gimbal_rates(np.array([0.0, sol.final_time])), 0.0, atol=1e-6)
    np.testing.assert_allclose(sol.coefficients.sum(axis=0), 0.0, atol=1e-9)  # Eq. (7)
    # rest at the end: the body rate of Eq. (5) vanishes there
    np.testing.assert_allclose(sol.body_rate(sol.final_time), 0.0, atol=1e-6)
    assert all(v < 1e-6 for v in sol.boundary_residuals().values())


def test_paper_plan_is_the_papers_maneuver() -> None:
    p = paper_solution().problem
    m = Maneuver.paper()
    np.testing.assert_allclose(p.initial_attitude, m.initial_attitude, atol=1e-15)
    np.testing.assert_allclose(p.target_attitude, m.target_attitude, atol=1e-15)
    assert p.duration == 150.0 and p.degree == 4 and p.return_gimbals
    np.testing.assert_allclose(p.total_momentum, 0.0, atol=1e-12)


def test_min_measure_matches_an_independent_fine_grid() -> None:
    """The optimizer's epigraph value equals min m on a 0.005 s grid of gimbal angles
    integrated from the rates (trapezoid rule), not evaluated from the polynomial."""
    sol = paper_solution()
    t = np.linspace(0.0, sol.final_time, 30001)
    rates = sol.gimbal_rates(t)
    sigma = np.concatenate(
        [np.zeros((1, 4)), np.cumsum(0.5 * (rates[1:] + rates[:-1]) * np.diff(t)[:, None], 0)]
    )
    m = physics.singularity_measure(sigma, sol.problem.cluster.pyramid_angle)
    z = sol.diagnostics["grid_min_singularity_measure"]
    assert z == pytest.approx(m.min(), abs=1e-4)
    assert sol.min_singularity_measure() == pytest.approx(m.min(), abs=1e-6)


def test_open_loop_rates_steer_the_env_to_the_target() -> None:
    """The kinematics-only plan is a solution of the full dynamics (Eq. 14): the env,
    driven by the plan's gimbal rates (averaged over each interval), ends at rest on
    the target with the gimbals back at 0 and m never below the plan's minimum."""
    sol = paper_solution()
    dt = 0.25
    env = gym.make("CMGSlew-v0", scenario="paper", dt=dt, horizon=150.0)
    env.reset()
    m_min = np.inf
    for i in range(int(round(150.0 / dt))):
        rate = (sol.gimbal_angles((i + 1) * dt) - sol.gimbal_angles(i * dt)) / dt
        _, _, _, _, info = env.step(rate / env.unwrapped.max_gimbal_rate)
        m_min = min(m_min, info["singularity_measure"])
    assert info["attitude_error_deg"] < 1e-3
    assert np.linalg.norm(info["omega"]) < 1e-10
    np.testing.assert_allclose(info["gimbal_angles"], 0.0, atol=1e-9)
    assert m_min == pytest.approx(sol.min_singularity_measure(), abs=1e-4)


def test_reference_attitude_and_rate_are_consistent() -> None:
    sol = paper_solution()
    t = np.linspace(0.0, 150.0, 31)
    q_ivp = _propagate(sol, t)
    q = sol.quaternion(t)
    np.testing.assert_allclose(np.abs(np.sum(q * q_ivp, -1)), 1.0, atol=1e-11)
    # Eq. (13): omega = 2 H(q) q_dot, with q_dot by central differences
    tc = np.linspace(5.0, 145.0, 8)
    q_dot = (sol.quaternion(tc + 1e-3) - sol.quaternion(tc - 1e-3)) / 2e-3
    omega = physics.body_rate_from_quaternion_rate(sol.quaternion(tc), q_dot)
    np.testing.assert_allclose(sol.body_rate(tc), omega, atol=1e-8)


def test_gimbal_rates_are_the_derivative_of_gimbal_angles() -> None:
    sol = paper_solution()
    t = np.array([[3.0, 40.0], [75.5, 149.0]])
    fd = (sol.gimbal_angles(t + 1e-4) - sol.gimbal_angles(t - 1e-4)) / 2e-4
    assert sol.gimbal_rates(t).shape == (2, 2, 4)
    np.testing.assert_allclose(sol.gimbal_rates(t), fd, atol=1e-9)
    fd2 = (sol.gimbal_rates(t + 1e-4) - sol.gimbal_rates(t - 1e-4)) / 2e-4
    np.testing.assert_allclose(sol.gimbal_accelerations(t), fd2, atol=1e-9)


def test_reference_holds_outside_the_maneuver() -> None:
    sol = paper_solution()
    np.testing.assert_allclose(sol.gimbal_rates(np.array([-1.0, 151.0, 500.0])), 0.0)
    np.testing.assert_allclose(sol.gimbal_angles(300.0), sol.gimbal_angles(150.0))
    np.testing.assert_allclose(sol.quaternion(300.0), sol.final_attitude, atol=1e-15)
    assert sol.gimbal_angles(7.0).shape == (4,)


def test_small_problem_optimizes_to_feasibility() -> None:
    """A short 40 deg yaw slew, solved from scratch: every boundary condition met, and
    the reported minimum m equals the plan's own on a fine grid."""
    m = Maneuver.paper()
    rot = np.array([math.cos(math.radians(20)), 0.0, 0.0, math.sin(math.radians(20))])
    problem = OpenLoopProblem(
        initial_attitude=m.initial_attitude,
        target_attitude=physics.quaternion_multiply(rot, m.initial_attitude),
        duration=60.0,
        steps=40,
    )
    sol = optimize(problem, starts=3, seed=1, coarse_steps=20, refine=1)
    d = sol.diagnostics
    assert d["starts"] == 3 and 1 <= d["feasible_starts"] <= 3 and d["starts_at_best"] >= 1
    assert d["wall_time_s"] > 0 and d["iterations"] > 0
    q_end = _propagate(sol, np.array([sol.final_time]))[-1]
    assert (
        physics.attitude_error_angle(q_end / np.linalg.norm(q_end), problem.target_attitude) < 1e-6
    )
    assert all(v < 1e-6 for v in sol.boundary_residuals().values())
    assert d["grid_min_singularity_measure"] == pytest.approx(
        sol.min_singularity_measure(), abs=2e-4
    )
    assert sol.min_singularity_measure() > 0.5


def test_minimum_time_with_rate_limit() -> None:
    """The hardware-limit variant: with |sigma_dot| <= 0.015 rad/s (the 150 s plan peaks
    at 0.024) and m >= 0.5, the final time is free and the shortest is found."""
    problem = paper_problem(
        steps=60, rate_limit=0.015, final_time_bounds=(60.0, 400.0), min_measure=0.5
    )
    sol = optimize(problem, starts=2, seed=0, coarse_steps=30, refine=1)
    assert 60.0 < sol.final_time < 400.0
    t = np.linspace(0.0, sol.final_time, 60 + 1)  # the constraint grid
    # to 1e-6: the final polish onto the stored 0.1 s attitude grid moves the rates slightly
    assert np.abs(sol.gimbal_rates(t)).max() <= 0.015 * (1 + 1e-6)
    assert sol.max_gimbal_rate() <= 0.015 * 1.01
    assert sol.min_singularity_measure() >= 0.5 - 1e-3
    assert all(v < 1e-6 for v in sol.boundary_residuals().values())


def test_save_load_roundtrip(tmp_path: Path) -> None:
    sol = paper_solution()
    path = sol.save(tmp_path / "plan.json")
    back = OpenLoopSolution.load(path)
    np.testing.assert_array_equal(back.coefficients, sol.coefficients)
    t = np.linspace(0, 200, 17)
    np.testing.assert_allclose(back.quaternion(t), sol.quaternion(t), atol=0)
    assert back.diagnostics["starts"] == sol.diagnostics["starts"]


def test_corrupted_file_is_rejected_naming_the_problem(tmp_path: Path) -> None:
    data = json.loads(PAPER_SOLUTION_FILE.read_text())
    data["coefficients"][1][2] += 1e-3
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(data))
    with pytest.raises(
        ValueError, match=r"bad\.json: corrupted.*boundary condition.*\(0\.0, -30\.0, 0\.0\) deg"
    ):
        OpenLoopSolution.load(bad)
    del data["coefficients"]
    bad.write_text(json.dumps(data))
    with pytest.raises(ValueError, match="corrupted.*coefficients"):
        OpenLoopSolution.load(bad)
    bad.write_text("{not json")
    with pytest.raises(ValueError, match="not JSON"):
        OpenLoopSolution.load(bad)


def test_shipped_file_is_regenerable_by_its_recorded_settings(tmp_path: Path) -> None:
    """The command its docstring names (``cmg-gym optimize --maneuver paper --save``, about
    4 s on one core) records the file's problem and optimizer settings and plans the file's
    maneuver again: every gimbal angle to 1e-6 rad, not bit for bit (SLSQP's path follows
    the last bits of the arithmetic; measured 6e-9 rad)."""
    shipped = paper_solution()
    d = shipped.diagnostics
    assert d["starts"] == 32 and d["seed"] == 0 and d["success"]
    assert d["starts_at_best"] >= 2
    path = tmp_path / "paper_solution.json"
    assert main(["optimize", "--maneuver", "paper", "--save", str(path)]) == 0
    sol = OpenLoopSolution.load(path)
    assert sol.problem.to_dict() == shipped.problem.to_dict()
    settings = ("method", "objective", "starts", "seed", "scale", "coarse_steps", "best_tolerance")
    assert {k: sol.diagnostics[k] for k in settings} == {k: d[k] for k in settings}
    assert sol.final_time == shipped.final_time
    t = np.linspace(0.0, shipped.final_time, 1501)
    np.testing.assert_allclose(sol.gimbal_angles(t), shipped.gimbal_angles(t), rtol=0, atol=1e-6)
    assert sol.min_singularity_measure() == pytest.approx(
        shipped.min_singularity_measure(), abs=1e-9
    )


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"degree": 3}, "degree"),
        ({"steps": 5}, "steps"),
        ({"rate_limit": 0.0}, "rate_limit"),
        ({"final_time_bounds": (10.0, 5.0)}, "final_time_bounds"),
        ({"min_measure": 0.5}, "min_measure"),
        ({"return_gimbals": False, "final_gimbal_angles": np.zeros(4)}, "final_gimbal_angles"),
        ({"final_gimbal_angles": [0.0, np.inf, 0.0, 0.0]}, "final_gimbal_angles"),
    ],
)
def test_bad_problem_raises(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        paper_problem(**kwargs)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"duration": -1.0}, "duration"),
        ({"initial_gimbal_angles": [0.0, 0.0, np.nan, 0.0]}, "initial_gimbal_angles"),
        ({"target_attitude": [1.0, 1.0, 0.0, 0.0]}, "target_attitude"),
    ],
)
def test_bad_maneuver_raises(kwargs: dict, match: str) -> None:
    args = {"initial_attitude": [1.0, 0.0, 0.0, 0.0], "target_attitude": [0.0, 0.0, 0.0, 1.0]}
    with pytest.raises(ValueError, match=match):
        OpenLoopProblem(**{**args, **kwargs})


def test_bad_optimizer_settings_raise() -> None:
    with pytest.raises(ValueError, match="starts"):
        optimize(paper_problem(), starts=0)
    with pytest.raises(ValueError, match="refine"):
        optimize(paper_problem(), refine=0)
    with pytest.raises(ValueError, match="initial"):
        multistart(paper_problem(), starts=0, initial=np.zeros((3, 4)))


def _yaw_problem(**kwargs: object) -> OpenLoopProblem:
    """A 40 deg yaw slew from the paper's start in 60 s, on 40 steps."""
    m = Maneuver.paper()
    rot = np.array([math.cos(math.radians(20)), 0.0, 0.0, math.sin(math.radians(20))])
    args = {
        "initial_attitude": m.initial_attitude,
        "target_attitude": physics.quaternion_multiply(rot, m.initial_attitude),
        "duration": 60.0,
        "steps": 40,
    }
    return OpenLoopProblem(**{**args, **kwargs})


def test_propagation_is_fourth_order_and_both_of_its_paths_agree() -> None:
    """propagate_attitude along the paper plan's gimbal history against scipy: the error
    falls about 16x per halving of the step (classical RK4). With a negligible nonzero
    H the step-by-step path (Eq. 5 depends on q) gives the linear path's result."""
    sol = paper_solution()
    p = sol.problem
    exact = _propagate(sol, np.array([sol.final_time]))[-1]

    def final(problem: OpenLoopProblem, steps: int, nodes: bool = False) -> np.ndarray:
        sigma = sol.gimbal_angles(np.linspace(0.0, 1.0, 2 * steps + 1) * sol.final_time)
        q = propagate_attitude(problem, sigma, sol.final_time, nodes=nodes)
        return q[-1] if nodes else q

    def distance(a: np.ndarray, b: np.ndarray) -> float:
        # |a - b| in the nearer hemisphere; arccos of the dot product resolves only 1e-7 rad
        return float(np.linalg.norm(a - np.sign(a @ b) * b))

    errors = np.array([distance(final(p, n), exact) for n in (25, 50, 100)])
    assert np.all((errors[:-1] / errors[1:] > 14.0) & (errors[:-1] / errors[1:] < 18.0))
    np.testing.assert_allclose(final(p, 50, nodes=True), final(p, 50), atol=1e-14)
    # H = 1e-6 N m s turns the body by ~1e-8 rad over the slew
    tiny = replace(p, total_momentum=np.array([1e-6, 0.0, 0.0]))
    assert not tiny.zero_momentum and p.zero_momentum
    assert distance(final(tiny, 50), final(p, 50)) < 1e-7


def test_nonzero_momentum_plan_meets_the_target_by_independent_integration() -> None:
    """With H != 0 the body rate of Eq. (5) depends on the attitude; the plan still ends
    on the target and its stored reference follows scipy's integration."""
    problem = _yaw_problem(total_momentum=np.array([30.0, -20.0, 10.0]))
    sol = optimize(problem, starts=3, seed=1, coarse_steps=20, refine=1)
    t = np.linspace(0.0, sol.final_time, 13)
    q_ivp = _propagate(sol, t)
    np.testing.assert_allclose(np.abs(np.sum(sol.quaternion(t) * q_ivp, -1)), 1.0, atol=1e-11)
    q_end = q_ivp[-1] / np.linalg.norm(q_ivp[-1])
    assert physics.attitude_error_angle(q_end, problem.target_attitude) < 1e-6
    assert all(v < 1e-6 for v in sol.boundary_residuals().values())


@pytest.mark.parametrize(
    "kwargs",
    [
        {},
        {"initial_gimbal_angles": [0.3, -0.2, 0.1, 0.0], "final_gimbal_angles": np.zeros(4)},
        {"total_momentum": [30.0, -20.0, 10.0]},
        {"rate_limit": 0.02, "final_time_bounds": (40.0, 90.0), "min_measure": 0.5},
    ],
)
def test_constraint_jacobians_match_central_differences(kwargs: dict) -> None:
    """The optimizer's Jacobians (attitude: batched forward differences of the one
    propagation; singularity measure and rate limit: analytic) against central
    differences of the constraint functions themselves."""
    tr = _Transcription(_yaw_problem(steps=20, **kwargs))
    v = tr.initial(np.random.default_rng(2).normal(scale=0.3, size=tr.nx))
    pairs = [(tr.attitude_fun, tr.attitude_jac), (tr.measure, tr.measure_jac)]
    if tr.problem.rate_limit is not None:
        pairs.append((tr.rate, tr.rate_jac))
    for fun, jac in pairs:
        step = 1e-5 * np.maximum(1.0, np.abs(v))
        fd = np.stack(
            [(fun(v + e) - fun(v - e)) / (2 * e[j]) for j, e in enumerate(np.diag(step))], -1
        )
        np.testing.assert_allclose(jac(v), fd, rtol=1e-4, atol=1e-6)


def test_optimize_is_multistart_then_refinement() -> None:
    """optimize's phase 1 is multistart (same starts, same objectives) and its winner
    is the refined best candidate; a candidate refines only on its own problem."""
    problem = _yaw_problem()
    candidates = multistart(problem, starts=3, seed=1, coarse_steps=20)
    assert len(candidates) == 3 and all(c.problem.steps == 20 for c in candidates)
    sol = optimize(problem, starts=3, seed=1, coarse_steps=20, refine=1)
    assert sol.diagnostics["start_objectives"] == [
        c.objective if c.feasible else None for c in candidates
    ]
    first = min((c for c in candidates if c.feasible), key=lambda c: c.objective)
    best = refine_candidate(problem, first)
    assert best.problem.steps == problem.steps and best.feasible
    assert -best.objective == pytest.approx(
        sol.diagnostics["grid_min_singularity_measure"], abs=1e-6
    )
    # the winner is then polished onto the stored attitude grid: a relative nudge
    np.testing.assert_allclose(best.coefficients, sol.coefficients, rtol=1e-5)
    assert best.solution().min_singularity_measure() == pytest.approx(
        sol.min_singularity_measure(), abs=1e-5
    )
    with pytest.raises(ValueError, match="candidate"):
        refine_candidate(replace(problem, duration=50.0), best)
    assert COARSE_STEPS == 50 and sol.diagnostics["coarse_steps"] == 20


def test_a_warm_start_at_the_optimum_needs_no_random_start() -> None:
    """Started only from the shipped plan's coefficients, SLSQP stays at that optimum."""
    shipped = paper_solution()
    sol = optimize(paper_problem(), starts=0, initial=shipped.coefficients, refine=1)
    d = sol.diagnostics
    assert d["starts"] == 0 and d["warm_starts"] == 1 and d["feasible_starts"] == 1
    assert sol.min_singularity_measure() == pytest.approx(
        shipped.min_singularity_measure(), abs=1e-5
    )
    np.testing.assert_allclose(sol.coefficients, shipped.coefficients, atol=1e-3)


def test_gimbals_can_end_at_other_angles_than_they_start(tmp_path: Path) -> None:
    """A re-plan from a mid-maneuver state: gimbals from sigma_0 != 0 (so the body turns
    at t = 0, Eq. 5 with H = 0) back to 0, where the body comes to rest on the target."""
    sigma0 = np.array([0.3, -0.2, 0.1, 0.0])
    problem = _yaw_problem(initial_gimbal_angles=sigma0, final_gimbal_angles=np.zeros(4))
    sol = optimize(problem, starts=3, seed=1, coarse_steps=20, refine=1)
    np.testing.assert_allclose(sol.gimbal_angles(0.0), sigma0, atol=1e-12)
    np.testing.assert_allclose(sol.gimbal_angles(sol.final_time), 0.0, atol=1e-6)
    assert np.linalg.norm(sol.body_rate(0.0)) > 1e-3
    np.testing.assert_allclose(sol.body_rate(sol.final_time), 0.0, atol=1e-6)
    q_end = _propagate(sol, np.array([sol.final_time]))[-1]
    error = physics.attitude_error_angle(q_end / np.linalg.norm(q_end), problem.target_attitude)
    assert error < 1e-6
    assert all(v < 1e-6 for v in sol.boundary_residuals().values())
    back = OpenLoopSolution.load(sol.save(tmp_path / "replan.json"))
    np.testing.assert_array_equal(back.problem.final_gimbal_angles, np.zeros(4))
    # the shipped file predates the field: it loads with the gimbals returning
    assert "final_gimbal_angles" not in json.loads(PAPER_SOLUTION_FILE.read_text())["problem"]
    assert paper_solution().problem.final_gimbal_angles is None

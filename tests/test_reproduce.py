"""The reproduction harness: momentum envelope, singularity classification, sweep
logic, the figures and JSON, and the two CLI subcommands."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from baselines.open_loop import OpenLoopSolution, paper_solution
from baselines.reproduce import (
    MET_SINGULARITY,
    SINGULARITY_THRESHOLD,
    _sweep_summary,
    closed_loop_run,
    envelope_momentum,
    reproduce,
    saturation_ratio,
    singular_direction,
    yaw_sweep,
)
from cmg_gym import physics
from cmg_gym.cli import main
from cmg_gym.io import write_json
from cmg_gym.params import CMGCluster

CL = CMGCluster()


def test_envelope_matches_brute_force_maximum() -> None:
    """max over sigma of u . h(sigma): each CMG maximized on its own on a fine grid."""
    rng = np.random.default_rng(0)
    grid = np.linspace(-np.pi, np.pi, 20001)
    for _ in range(5):
        u = rng.normal(size=3)
        u /= np.linalg.norm(u)
        best = 0.0
        for i in range(4):
            sigma = np.zeros((grid.size, 4))
            sigma[:, i] = grid
            col = physics.unit_momenta(sigma, CL.pyramid_angle)[:, :, i]
            best += CL.wheel_momentum * np.max(col @ u)
        assert envelope_momentum(u, CL) == pytest.approx(best, rel=1e-7)
    # along the pyramid axis the flat 15 deg pyramid holds only 4 h sin(delta)
    assert envelope_momentum(np.array([0.0, 0.0, 1.0]), CL) == pytest.approx(
        4 * CL.wheel_momentum * np.sin(CL.pyramid_angle), rel=1e-12
    )


def test_saturation_and_internal_singularities_are_told_apart() -> None:
    # all four momenta at their largest z component: the saturation surface
    sat = np.full(4, np.pi / 2)
    assert physics.singularity_measure(sat, CL.pyramid_angle) < 1e-12
    assert saturation_ratio(sat, CL) == pytest.approx(1.0, abs=1e-9)
    # a classical internal singularity of the pyramid (m = 0, momentum well inside)
    internal = np.radians([-90.0, 0.0, 90.0, 0.0])
    assert physics.singularity_measure(internal, CL.pyramid_angle) < 1e-12
    assert saturation_ratio(internal, CL) < 0.9
    # the singular direction is one the cluster cannot torque about
    for sigma in (sat, internal):
        u = singular_direction(sigma, CL)
        np.testing.assert_allclose(u @ physics.cmg_jacobian(sigma, CL), 0.0, atol=1e-9)


def test_saturation_ratio_is_one_at_the_envelope_in_any_direction() -> None:
    """The gimbal angles maximizing u . h put the cluster on the saturation surface."""
    u = np.array([0.3, -0.5, 0.81])
    u /= np.linalg.norm(u)
    a = physics.unit_momenta(np.zeros(4), CL.pyramid_angle)
    b = physics.unit_momenta(np.full(4, np.pi / 2), CL.pyramid_angle)
    sigma = np.arctan2(u @ b, u @ a)  # each CMG at its largest u component
    assert saturation_ratio(sigma, CL) == pytest.approx(1.0, abs=1e-9)


def test_sweep_summary_logic() -> None:
    offsets = np.array([-3.0, -2.0, -1.0, 0.0, 1.0, 2.0, 3.0])
    m = np.array([0.0, 0.05, 0.5, 0.6, 0.5, 0.3, 0.005])
    ratio = np.array([0.99, 0.97, 0.3, 0.3, 0.3, 0.3, 0.5])
    s = _sweep_summary(offsets, m, ratio, np.zeros(7))
    assert s["max_offset_positive_deg"] == 2.0 and s["max_offset_negative_deg"] == -1.0
    assert s["beyond_positive"]["yaw_offset_deg"] == 3.0
    assert s["beyond_positive"]["kind"] == "internal"
    # -2 fails the threshold but has not met the singularity; -3 has: saturation
    assert s["beyond_negative"]["yaw_offset_deg"] == -3.0
    assert s["beyond_negative"]["kind"] == "saturation"
    assert m[1] >= MET_SINGULARITY and m[1] < SINGULARITY_THRESHOLD


def test_yaw_sweep_finds_a_limit_between_twenty_and_sixty_degrees() -> None:
    sw = yaw_sweep(paper_solution(), np.array([-60.0, 0.0, 20.0, 60.0]), dt=0.5)
    for law in ("pseudoinverse", "null_motion"):
        s = sw[law]
        assert s["max_offset_positive_deg"] == 20.0 and s["max_offset_negative_deg"] == 0.0
        assert min(s["min_singularity_measure"][1:3]) > 0.5
        assert s["beyond_positive"]["kind"] == "saturation"
        assert s["beyond_negative"]["kind"] == "saturation"


def test_closed_loop_run_records_consistent_histories() -> None:
    sol = paper_solution()
    run = closed_loop_run(sol, 20.0, null_motion=True, dt=0.5)
    n = run["time"].size
    assert n == 401 and run["gimbal_rates"].shape == (400, 4)
    # the mean torque of each interval is C sigma_dot at its middle, to O(dt^2)
    mid = run["gimbal_angles"][:-1] + 0.25 * run["gimbal_rates"]
    torque = np.einsum("nij,nj->ni", physics.cmg_jacobian(mid, CL), run["gimbal_rates"])
    np.testing.assert_allclose(run["torque"], torque, atol=1e-3 * np.abs(torque).max())
    np.testing.assert_allclose(
        run["gimbal_angles"][1:] - run["gimbal_angles"][:-1], 0.5 * run["gimbal_rates"], atol=1e-12
    )
    assert float(run["final_attitude_error_deg"]) < 0.01


def test_reproduce_writes_figures_and_json(tmp_path: Path) -> None:
    results = reproduce(
        tmp_path / "figs", dt=0.5, sweep_offsets_deg=np.array([0.0, 30.0]), local_optima_starts=0
    )
    names = sorted(p.name for p in (tmp_path / "figs").glob("*.png"))
    assert names == [f"fig{i:02d}.png" for i in range(1, 13)] + ["sweep.png"]
    assert all((tmp_path / "figs" / n).stat().st_size > 5000 for n in names)
    ol, cl = results["open_loop"], results["closed_loop"]
    np.testing.assert_allclose(ol["final_gimbal_angles_deg"], 0.0, atol=1e-6)
    assert ol["min_singularity_measure"] == pytest.approx(
        paper_solution().min_singularity_measure()
    )
    # the paper's closed-loop points, as measured by the harness
    assert np.max(np.abs(cl["pseudoinverse"]["final_gimbal_angles_deg"])) > 1.0
    np.testing.assert_allclose(cl["null_motion"]["final_gimbal_angles_deg"], 0.0, atol=0.05)
    assert (
        cl["pseudoinverse"]["final_singularity_measure"]
        < cl["null_motion"]["final_singularity_measure"]
    )
    path = write_json(tmp_path / "r.json", results)
    assert json.loads(path.read_text())["sweep"]["yaw_offsets_deg"] == [0.0, 30.0]


def test_cli_optimize_writes_summary_and_solution(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    code = main(
        [
            "optimize", "--starts", "2", "--steps", "40", "--seed", "3",
            "--json", str(tmp_path / "o.json"), "--save", str(tmp_path / "s.json"),
        ]
    )  # fmt: skip
    assert code == 0
    out = capsys.readouterr().out
    assert "min singularity measure" in out and "wall time" in out
    summary = json.loads((tmp_path / "o.json").read_text())
    sol = OpenLoopSolution.load(tmp_path / "s.json")
    assert summary["min_singularity_measure"] == pytest.approx(sol.min_singularity_measure())
    assert summary["max_gimbal_rate_deg_per_s"] == pytest.approx(np.degrees(sol.max_gimbal_rate()))
    assert all(v < 1e-6 for v in summary["constraint_residuals"].values())


def test_cli_reproduce_rejects_bad_sweep_step(capsys: pytest.CaptureFixture) -> None:
    assert main(["reproduce", "--sweep-step-deg", "0"]) == 2
    assert "--sweep-step-deg" in capsys.readouterr().err

"""The learned planner: its dataset format, its plans' boundary conditions, the policies'
check against a wrong model, and ``learned_plan`` without torch."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

from baselines.learned_plan import (
    MODEL_FILE,
    LearnedPlanError,
    LearnedPlanPolicy,
    LearnedPlanWarning,
    PlanModel,
    shipped_model,
)
from baselines.open_loop import optimize, plan_from_parameters
from baselines.plan_dataset import (
    PlanDataset,
    PlanSettings,
    draw_slew,
    load_plans,
    slew_problem,
    solve_chunk,
)
from cmg_gym.config import SlewConfig
from tests.test_torch_free import run_without_torch

SETTINGS = PlanSettings(seed=3, yaw_every=2, reference_every=2)


@pytest.fixture(scope="module")
def chunk() -> PlanDataset:
    # slew 0 random (with the reference planner's solve), slew 1 paper_yaw_offset
    import dataclasses

    return PlanDataset(solve_chunk(dataclasses.asdict(SETTINGS), 0, 2), SETTINGS)


def test_dataset_round_trips(chunk, tmp_path):
    path = chunk.save(tmp_path / "plans.npz")
    back = load_plans(path)
    assert back.settings == SETTINGS and back.digest == chunk.digest
    for key, value in chunk.arrays.items():
        np.testing.assert_array_equal(back[key], value, err_msg=key)
    # the labels are plans: status, the reference solved on even slews only
    assert back["status"].tolist() == [0, 0]
    assert back["scenario"].tolist() == [0, 1]
    assert np.isfinite(back["reference_min_measure"][0]) and back["reference_status"][1] == -1
    assert np.all(back["min_measure"] > 0.3)


def test_a_slew_is_a_function_of_its_seed(chunk):
    import dataclasses

    # the same slew as the second of a chunk and alone: the same label, bit for bit
    alone = solve_chunk(dataclasses.asdict(SETTINGS), 1, 2)
    np.testing.assert_array_equal(alone["parameters"][0], chunk["parameters"][1])


@pytest.mark.parametrize("damage", ["truncate", "flip", "digest"])
def test_a_damaged_dataset_is_refused_naming_the_file(chunk, tmp_path, damage):
    path = chunk.save(tmp_path / "plans.npz")
    blob = bytearray(path.read_bytes())
    if damage == "truncate":
        path.write_bytes(bytes(blob[: len(blob) // 2]))
    elif damage == "flip":
        # a byte inside the first member's data: its CRC no longer matches
        blob[200] ^= 0xFF
        path.write_bytes(bytes(blob))
    else:
        # a consistent file whose labels were changed after the digest was taken
        arrays = dict(chunk.arrays)
        arrays["parameters"] = arrays["parameters"] + 1e-9
        meta = np.array(json.dumps(chunk.meta()))
        with open(path, "wb") as f:
            np.savez(f, meta=meta, **arrays)
    with pytest.raises(ValueError) as err:
        load_plans(path)
    message = str(err.value)
    assert str(path) in message and "\n" not in message


def test_any_parameters_give_a_plan_at_rest_at_both_ends_with_the_gimbals_back():
    # Eq. (7) and the return by construction: even random parameters, unpolished
    _, q0, sigma0 = draw_slew(0, SETTINGS)
    problem = slew_problem(q0, sigma0, SETTINGS)
    x = np.random.default_rng(0).normal(size=8)
    sol = plan_from_parameters(problem, x, polish=0)
    np.testing.assert_allclose(sol.gimbal_rates(0.0), 0.0, atol=1e-13)
    np.testing.assert_allclose(sol.gimbal_rates(problem.duration), 0.0, atol=1e-13)
    np.testing.assert_allclose(sol.gimbal_angles(problem.duration), sigma0, atol=1e-12)


def test_the_shipped_model_plans_a_held_out_slew_onto_the_target():
    _, q0, sigma0 = draw_slew(10_000_000, PlanSettings())
    problem = slew_problem(q0, sigma0, PlanSettings())
    policy = LearnedPlanPolicy.for_config(SlewConfig(scenario="random"), fallback="raise")
    sol = policy.solve(problem)
    res = sol.boundary_residuals()
    assert res["final_attitude"] < 1e-6
    assert res["initial_gimbal_rates"] < 1e-13 and res["final_gimbal_rates"] < 1e-13
    assert res["gimbal_return"] < 1e-12
    assert policy.model_fallbacks == 0


def test_learned_plan_tracked_returns_the_gimbals_and_lands():
    from baselines.evaluation import evaluate
    from baselines.policies import make_policy

    policy = make_policy("learned_plan", SlewConfig(scenario="random"))
    with warnings.catch_warnings():
        warnings.simplefilter("error", LearnedPlanWarning)
        result = evaluate(policy, "random", 2, 7_000_000, progress=False)
    for e in result.episodes:
        assert e["success"], e
        assert e["final_error_deg"] < 1e-3 and e["final_gimbal_drift_deg"] < 0.05, e
    assert policy.model_fallbacks == 0 and len(policy.plan_times) == 2


def _wrong_model() -> PlanModel:
    return shipped_model().random_like(seed=1)


def test_random_weights_are_caught_and_raise():
    _, q0, sigma0 = draw_slew(0, PlanSettings())
    problem = slew_problem(q0, sigma0, PlanSettings())
    policy = LearnedPlanPolicy.for_config(
        SlewConfig(scenario="random"), model=_wrong_model(), fallback="raise"
    )
    with pytest.raises(LearnedPlanError, match="learned plan rejected"):
        policy.solve(problem)


def test_random_weights_fall_back_to_the_optimizer_loudly():
    _, q0, sigma0 = draw_slew(0, PlanSettings())
    problem = slew_problem(q0, sigma0, PlanSettings())
    policy = LearnedPlanPolicy.for_config(SlewConfig(scenario="random"), model=_wrong_model())
    with pytest.warns(LearnedPlanWarning, match="planned by the optimizer"):
        sol = policy.solve(problem)
    assert policy.model_fallbacks == 1 and len(policy.events) == 1
    assert sol.diagnostics["method"] == "SLSQP"
    assert sol.boundary_residuals()["final_attitude"] < 1e-6


def test_a_damaged_model_file_is_refused_naming_it(tmp_path):
    model = shipped_model()
    path = model.save(tmp_path / "m.json")
    weights = path.with_suffix(".safetensors")
    blob = bytearray(weights.read_bytes())
    blob[-3] ^= 0xFF
    weights.write_bytes(bytes(blob))
    with pytest.raises(ValueError) as err:
        PlanModel.load(path)
    assert str(path) in str(err.value) and "weights_sha256" in str(err.value)


def test_learned_plan_evaluates_without_torch(tmp_path):
    out = tmp_path / "result.json"
    proc = run_without_torch(f"""
        import json
        from baselines.evaluation import evaluate
        from baselines.policies import make_policy
        from cmg_gym.config import SlewConfig
        policy = make_policy("learned_plan", SlewConfig(scenario="random"))
        result = evaluate(policy, "random", 1, 7_000_000, progress=False)
        assert not set(sys.modules) & {{"torch", "stable_baselines3"}}
        json.dump(result.episodes[0], open({str(out)!r}, "w"))
    """)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert json.loads(out.read_text())["success"]
    assert MODEL_FILE.exists()


def test_the_polished_plan_is_at_least_as_good_and_on_target():
    # a slew whose learned plan is short of the optimum (on many, the start's m is the
    # plan's min m and the learned plan is already optimal)
    _, q0, sigma0 = draw_slew(10_000_005, PlanSettings())
    problem = slew_problem(q0, sigma0, PlanSettings())
    config = SlewConfig(scenario="random")
    plain = LearnedPlanPolicy.for_config(config, fallback="raise").solve(problem)
    polished = LearnedPlanPolicy.for_config(config, polish=True, fallback="raise").solve(problem)
    m0 = plain.diagnostics["grid_min_singularity_measure"]
    m1 = polished.diagnostics["grid_min_singularity_measure"]
    assert polished.diagnostics["method"] == "SLSQP" and m1 >= m0 - 1e-9
    assert polished.boundary_residuals()["final_attitude"] < 1e-6
    # at the optimum the reference's planner reaches from 4 random starts
    best = optimize(problem, starts=4, refine=1).diagnostics["grid_min_singularity_measure"]
    assert m0 < best - 1e-3 and m1 >= best - 1e-4, (m0, m1, best)

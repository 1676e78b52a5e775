"""The evaluation loop and ``cmg-gym evaluate``: seeds, determinism, every per-episode
number recomputed from single-env rollouts, and clear errors."""

from __future__ import annotations

import json
import math
from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest

import cmg_gym  # noqa: F401
from baselines import cli_evaluate
from baselines.evaluation import evaluate, yaw_offset_options
from baselines.policies import make_policy
from cmg_gym import physics
from cmg_gym.cli import main
from cmg_gym.config import SlewConfig

SHORT = {"horizon": 30.0}


def _rollout(name: str, scenario: str, seed: int, **kwargs) -> dict:
    """One episode in the single env, by hand."""
    env = gym.make("CMGSlew-v0", scenario=scenario, **kwargs)
    policy = make_policy(name, env.unwrapped.config)
    obs, info = env.reset(seed=seed)
    sigma0, q0 = info["gimbal_angles"].copy(), info["quaternion"].copy()
    times, errors, measures, rates = [0.0], [info["attitude_error_deg"]], [], []
    measures.append(info["singularity_measure"])
    total, done, start = 0.0, False, True
    while not done:
        action, _ = policy.predict(obs, episode_start=np.array([start]))
        obs, reward, terminated, truncated, info = env.step(action)
        total += reward
        start, done = False, terminated or truncated
        times.append(info["time"])
        errors.append(info["attitude_error_deg"])
        measures.append(info["singularity_measure"])
        rates.append(info["gimbal_rates"].copy())
    return {
        "q0": q0,
        "sigma0": sigma0,
        "sigma_end": info["gimbal_angles"].copy(),
        "time": np.array(times),
        "error": np.array(errors),
        "measure": np.array(measures),
        "rates": np.array(rates),
        "return": total,
        "success": info["is_success"],
        "terminated": terminated,
        "omega_end": info["omega"].copy(),
        "dt": env.unwrapped.dt,
    }


def test_episode_i_is_the_single_env_seeded_seed_plus_i() -> None:
    result = evaluate(make_policy("sr", SlewConfig()), "random", 3, 11, SHORT, False, True)
    tol = SlewConfig().success_attitude_deg
    for i, ep in enumerate(result.episodes):
        ref = _rollout("sr", "random", 11 + i, **SHORT)
        traj = result.trajectories[i]
        assert ep["seed"] == 11 + i
        np.testing.assert_allclose(traj["quaternion"][0], ref["q0"], rtol=0, atol=1e-15)
        np.testing.assert_allclose(traj["attitude_error_deg"], ref["error"], rtol=1e-9, atol=1e-9)
        assert ep["episode_return"] == pytest.approx(ref["return"], rel=1e-9)
        assert ep["success"] == ref["success"]
        assert ep["final_error_deg"] == pytest.approx(ref["error"][-1], rel=1e-9)
        assert ep["final_body_rate"] == pytest.approx(np.linalg.norm(ref["omega_end"]), rel=1e-9)
        assert ep["min_singularity_measure"] == pytest.approx(ref["measure"].min(), rel=1e-9)
        effort = float(np.sum(ref["rates"] ** 2) * ref["dt"])
        assert ep["gimbal_effort_rad2_per_s"] == pytest.approx(effort, rel=1e-9)
        d = (ref["sigma_end"] - ref["sigma0"] + np.pi) % (2 * np.pi) - np.pi
        assert ep["final_gimbal_drift_deg"] == pytest.approx(math.degrees(np.linalg.norm(d)))
        # settling time by its definition: the last time outside the tolerance, + dt
        outside = [t for t, e in zip(ref["time"], ref["error"], strict=True) if e > tol]
        if not outside:
            assert ep["settling_time_s"] == 0.0
        elif ref["error"][-1] > tol:
            assert ep["settling_time_s"] is None
        else:
            assert ep["settling_time_s"] == pytest.approx(outside[-1] + ref["dt"])
        assert ep["initial_yaw_offset_deg"] is None
        assert ep["duration_s"] == pytest.approx(30.0)
        assert traj["time"].shape == (61,) and traj["gimbal_angles"].shape == (61, 4)


def test_same_seeds_same_numbers_other_seeds_other_numbers() -> None:
    policy = make_policy("gsr", SlewConfig())
    a = evaluate(policy, "random", 4, 5, SHORT, progress=False)
    b = evaluate(make_policy("gsr", SlewConfig()), "random", 4, 5, SHORT, progress=False)
    c = evaluate(policy, "random", 4, 6, SHORT, progress=False)
    assert a.episodes == b.episodes and a.aggregate == b.aggregate
    assert [e["final_error_deg"] for e in a.episodes[1:]] == [
        e["final_error_deg"] for e in c.episodes[:3]
    ]
    assert a.episodes[0]["final_error_deg"] != c.episodes[0]["final_error_deg"]
    assert a.trajectories is None


def test_aggregate_is_the_summary_of_the_episodes() -> None:
    r = evaluate(make_policy("pinv", SlewConfig()), "paper_yaw_offset", 6, 0, SHORT, False)
    errors = np.array([e["final_error_deg"] for e in r.episodes])
    a = r.aggregate
    assert a["episodes"] == 6
    assert a["success_rate"] == np.mean([e["success"] for e in r.episodes])
    assert a["final_error_deg_median"] == pytest.approx(np.median(errors))
    assert a["final_error_deg_max"] == pytest.approx(errors.max())
    assert a["final_error_deg_p95"] == pytest.approx(np.percentile(errors, 95))
    assert a["min_singularity_measure_min"] == min(e["min_singularity_measure"] for e in r.episodes)
    json.dumps(r.to_dict())  # JSON-ready


def test_yaw_offsets_recorded_for_the_paper_slews() -> None:
    offsets = [-30.0, 0.0, 12.5]
    r = evaluate(
        make_policy("sda", SlewConfig()),
        "paper",
        3,
        0,
        SHORT,
        progress=False,
        options=yaw_offset_options(np.radians(offsets)),
    )
    got = [e["initial_yaw_offset_deg"] for e in r.episodes]
    np.testing.assert_allclose(got, offsets, atol=1e-9)
    r2 = evaluate(make_policy("sda", SlewConfig()), "paper_yaw_offset", 4, 2, SHORT, False, True)
    for i, ep in enumerate(r2.episodes):
        q0 = r2.trajectories[i]["quaternion"][0]
        yaw = math.degrees(physics.quaternion_to_euler321(q0)[0])
        assert ep["initial_yaw_offset_deg"] == pytest.approx(yaw, abs=1e-9)
        assert abs(yaw) <= 40.0


def test_initial_error_follows_the_yaw_offset_option() -> None:
    offsets = np.radians([-20.0, 20.0])
    r = evaluate(
        make_policy("pinv", SlewConfig()),
        "paper",
        2,
        0,
        {"horizon": 1.0},
        progress=False,
        record=True,
        options=yaw_offset_options(offsets),
    )
    # a yaw offset about the inertial z axis changes the 150 deg yaw slew to 150 - offset
    for off, traj in zip(offsets, r.trajectories, strict=True):
        assert traj["attitude_error_deg"][0] == pytest.approx(150.0 - math.degrees(off), abs=1e-9)


def test_termination_ends_an_episode_early() -> None:
    # m(0) = 0.933 is below 0.95: every episode terminates on its first step
    r = evaluate(
        make_policy("pinv", SlewConfig()),
        "paper",
        2,
        0,
        {"terminate_on_singularity": 0.95, "horizon": 10.0},
        progress=False,
        record=True,
    )
    for ep, traj in zip(r.episodes, r.trajectories, strict=True):
        assert ep["terminated"] and ep["duration_s"] == pytest.approx(0.5)
        assert traj["time"].shape == (2,)
        assert ep["episode_return"] < -50.0  # the singularity penalty
    assert r.aggregate["terminated_rate"] == 1.0


def test_bad_inputs_give_clear_errors() -> None:
    policy = make_policy("pinv", SlewConfig())
    with pytest.raises(ValueError, match="episodes"):
        evaluate(policy, "paper", 0, 0, progress=False)
    with pytest.raises(ValueError, match="seed"):
        evaluate(policy, "paper", 1, -1, progress=False)
    with pytest.raises(ValueError, match="predict"):
        evaluate(object(), "paper", 1, 0, progress=False)
    with pytest.raises(ValueError, match="scenario"):
        evaluate(policy, "nowhere", 1, 0, progress=False)
    with pytest.raises(ValueError, match="env_kwargs: 'scenario'"):
        evaluate(policy, "paper", 1, 0, {"scenario": "random"}, progress=False)
    with pytest.raises(ValueError, match="unknown keys \\['horizn'\\]"):
        evaluate(policy, "paper", 1, 0, {"horizn": 5.0}, progress=False)
    with pytest.raises(ValueError, match="one dict per episode"):
        evaluate(policy, "paper", 2, 0, options=yaw_offset_options([0.0]), progress=False)
    with pytest.raises(ValueError, match="unknown keys"):
        evaluate(policy, "paper", 1, 0, options=[{"yaw": 0.1}], progress=False)
    with pytest.raises(ValueError, match="same keys"):
        evaluate(policy, "paper", 2, 0, options=[{"omega": np.zeros(3)}, {}], progress=False)
    with pytest.raises(ValueError, match="yaw offsets"):
        yaw_offset_options([np.nan])


# -- the command line ------------------------------------------------------------------


def test_cli_writes_the_numbers_evaluate_returns(tmp_path, capsys) -> None:
    path = tmp_path / "out" / "eval.json"
    argv = ["evaluate", "--policy", "sr", "--scenario", "random", "--episodes", "2"]
    argv += ["--seed", "4", "--env-kwarg", "horizon=20", "--json", str(path), "--no-progress"]
    assert main(argv) == 0
    out = capsys.readouterr().out
    data = json.loads(path.read_text())
    direct = evaluate(make_policy("sr", SlewConfig()), "random", 2, 4, {"horizon": 20}, False)
    assert data["episodes"] == json.loads(json.dumps(direct.episodes))
    assert data["aggregate"]["success_rate"] == direct.aggregate["success_rate"]
    assert data["env_kwargs"] == {"horizon": 20}
    assert "policy sr on scenario random" in out and "success" in out


def test_cli_yaw_offset_sweep(tmp_path) -> None:
    path = tmp_path / "sweep.json"
    argv = ["evaluate", "--policy", "pinv", "--yaw-offsets-deg", "-10", "10"]
    argv += ["--env-kwarg", "horizon=2", "--json", str(path), "--no-progress"]
    assert main(argv) == 0
    offsets = [e["initial_yaw_offset_deg"] for e in json.loads(path.read_text())["episodes"]]
    np.testing.assert_allclose(offsets, [-10.0, 10.0], atol=1e-9)


def test_cli_errors_name_what_is_accepted(capsys) -> None:
    assert main(["evaluate", "--policy", "no/such/agent.zip", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "pinv, sr, gsr, gradient, sda, gsr_tuned, pinv_fdi" in err
    assert "no/such/agent.zip" in err
    assert main(["evaluate", "--policy", "pinv", "--env-kwarg", "dtt=1", "--no-progress"]) == 2
    assert "unknown key 'dtt'" in capsys.readouterr().err
    assert main(["evaluate", "--policy", "pinv", "--scenario", "moon", "--no-progress"]) == 2
    assert "scenario" in capsys.readouterr().err
    argv = ["evaluate", "--policy", "pinv", "--scenario", "random", "--yaw-offsets-deg", "5"]
    assert main([*argv, "--no-progress"]) == 2


def test_cli_tries_the_policy_loaders(monkeypatch, capsys) -> None:
    calls = []

    def declines(path, config):
        calls.append(("declines", path))
        raise FileNotFoundError(f"no run at {path}")

    def accepts(path, config):
        calls.append(("accepts", path))
        return make_policy("sda", config)

    eps = [
        SimpleNamespace(name="b_accepts", load=lambda: accepts),
        SimpleNamespace(name="a_declines", load=lambda: declines),
    ]
    monkeypatch.setattr(cli_evaluate, "entry_points", lambda group: eps)
    policy, label = cli_evaluate.load_policy("runs/x", SlewConfig())
    assert calls == [("declines", "runs/x"), ("accepts", "runs/x")]
    assert label == "runs/x" and hasattr(policy, "predict")
    monkeypatch.setattr(cli_evaluate, "entry_points", lambda group: eps[1:])
    with pytest.raises(ValueError, match="a_declines: no run at runs/y"):
        cli_evaluate.load_policy("runs/y", SlewConfig())


def test_cli_passes_options_and_evaluates_in_the_trained_env(monkeypatch, tmp_path) -> None:
    seen = {}

    def loader(path, config, *, env_id="CMGSlew-v0", trust=False, allow_env_mismatch=False):
        seen.update(config=config, env_id=env_id, trust=trust, allow=allow_env_mismatch)
        return make_policy("sr", config)

    loader.trained_env = lambda path: ("CMGSlew-v0", {"scenario": "random", "horizon": 10.0})
    eps = [SimpleNamespace(name="x", load=lambda: loader)]
    monkeypatch.setattr(cli_evaluate, "entry_points", lambda group: eps)
    out = tmp_path / "e.json"
    argv = ["evaluate", "--policy", "runs/x", "--episodes", "1", "--trust"]
    assert main([*argv, "--json", str(out), "--no-progress"]) == 0
    data = json.loads(out.read_text())
    assert data["scenario"] == "random" and data["env_kwargs"] == {"horizon": 10.0}
    assert data["env_id"] == seen["env_id"] == "CMGSlew-v0"
    assert seen["trust"] is True and seen["allow"] is False
    assert seen["config"].horizon == 10.0 and seen["config"].scenario == "random"
    # the user's --scenario and --env-kwarg win over the trained ones
    argv += ["--scenario", "paper", "--env-kwarg", "horizon=5", "--json", str(out)]
    assert main([*argv, "--no-progress"]) == 0
    data = json.loads(out.read_text())
    assert data["scenario"] == "paper" and data["env_kwargs"] == {"horizon": 5}


def test_env_kwarg_parsing() -> None:
    got = cli_evaluate.parse_env_kwargs(["horizon=50", "terminate_on_singularity=None", "dt=0.25"])
    assert got == {"horizon": 50, "terminate_on_singularity": None, "dt": 0.25}
    with pytest.raises(ValueError, match="key=value"):
        cli_evaluate.parse_env_kwargs(["horizon"])

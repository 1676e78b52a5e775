"""cmg-gym compare: every policy x scenario row, the agents' table and the figures."""

from __future__ import annotations

import json

import numpy as np
import pytest
from stable_baselines3 import PPO

from baselines.registry import POLICIES, policy_names
from training.agents.format import model_exporter
from training.agents.loading import EnvMismatchWarning
from training.evaluation.compare import SCENARIOS, compare
from training.learning.vec_env import SB3VecEnv


def _untrained_agent(path, **env_kwargs):
    """An untrained PPO agent in the safe format, trained (nominally) with ``env_kwargs``."""
    path.mkdir()
    model = PPO("MlpPolicy", SB3VecEnv(1, **env_kwargs), seed=0, device="cpu")
    model_exporter("ppo", "CMGSlew-v0", env_kwargs, None, None)(model, path)
    (path / "summary.json").write_text(
        json.dumps({"algo": "ppo", "residual": None, "timesteps": 0, "wall_time_s": 0.0})
    )
    return path


def test_compare_writes_every_row_and_figure(tmp_path):
    agent = _untrained_agent(tmp_path / "untrained")
    out = tmp_path / "cmp"
    result = compare(out=out, episodes=2, agents=[str(agent)], progress=False, command="test")
    text = (out / "REPORT.md").read_text()
    rows = result["rows"]
    names = [*policy_names("compare"), "untrained"]
    assert {(r["policy"], r["scenario"]) for r in rows} == {
        (n, s) for n in names for s in SCENARIOS
    }
    assert rows[0]["policy"] == "reference"
    for name in policy_names("compare"):  # each described as the registry describes it
        assert f"`{name}`, {POLICIES[name].description}" in text
    for r in rows:
        assert r["episodes"] == (1 if r["scenario"] == "paper" else 2)
        assert 0.0 <= r["success_rate"] <= 1.0
        assert 0.0 <= r["min_singularity_measure"] <= (4 / 3) ** 3
        # Each step's reward lies in [-1.61, 0] with the default weights, 400 steps.
        assert -400 * 1.61 <= r["episode_return_mean"] <= 0
        assert f"| {r['policy']} | {r['env_id']} | {r['scenario']} | {r['episodes']} |" in text
    # The untrained agent cannot stop the spacecraft on target; the paper's controller can.
    by = {(r["policy"], r["scenario"]): r for r in rows}
    assert by[("untrained", "paper")]["success_rate"] == 0.0
    assert by[("reference", "paper")]["success_rate"] == 1.0
    assert "| untrained | ppo | - | 0 |" in text
    for png in result["figures"]:
        with open(png, "rb") as fh:
            assert fh.read(8) == b"\x89PNG\r\n\x1a\n"
        assert f"]({png.split('/')[-1]})" in text
    sweep = result["sweep"]["reference"]
    np.testing.assert_allclose(sweep["offset_deg"], np.arange(-40, 41, 5), atol=1e-9)


def test_compare_lists_agents_trained_in_other_reward_settings(tmp_path):
    """Reward weights may differ (listed in the report); what the agent observes may not."""
    tolerated = _untrained_agent(tmp_path / "heavy", singularity_weight=1.0)
    refused = _untrained_agent(tmp_path / "short", horizon=100.0)
    out = tmp_path / "cmp"
    with pytest.raises(ValueError, match="short.*horizon"):
        compare(out=out, episodes=1, agents=[str(refused), str(tolerated)], progress=False)
    with pytest.warns(EnvMismatchWarning, match="heavy.*singularity_weight"):
        result = compare(
            out=out, episodes=1, agents=[str(tolerated)], progress=False, command="t",
            classical=("reference",),
        )  # fmt: skip
    assert result["env_mismatch"] == {"heavy": {"singularity_weight": [1.0, 0.5]}}
    assert "`heavy`: singularity_weight 1.0 (here 0.5)" in (out / "REPORT.md").read_text()


def test_seed_spread_groups_seeds_and_reports_the_iqm():
    from scipy import stats

    from training.evaluation.compare import seed_spread

    rng = np.random.default_rng(0)
    per_episode = {}
    for name in ("ppo_v1_s0", "ppo_v1_s1", "ppo_v1_s2", "lonely_s0", "other"):
        for scenario in ("paper_yaw_offset", "random"):
            per_episode[(name, scenario)] = [
                {
                    "success": bool(rng.uniform() < 0.8),
                    "final_error_deg": float(rng.uniform(0, 1)),
                    "min_singularity_measure": float(rng.uniform(0, 1)),
                    "final_gimbal_drift_deg": float(rng.uniform(0, 10)),
                }
                for _ in range(8)
            ]
    out = seed_spread(per_episode, ["ppo_v1_s0", "ppo_v1_s1", "ppo_v1_s2", "lonely_s0", "other"])
    assert list(out) == ["ppo_v1"]  # one seed alone, or no seed suffix: no spread
    s = out["ppo_v1"]["random"]["final_error_deg"]
    scores = np.array(
        [[e["final_error_deg"] for e in per_episode[(n, "random")]] for n in s["seeds"]]
    )
    assert s["n_seeds"] == 3 and s["iqm"] == pytest.approx(stats.trim_mean(scores, 0.25, axis=None))
    assert s["iqm_ci_low"] <= s["iqm"] <= s["iqm_ci_high"]
    rates = out["ppo_v1"]["random"]["success_rate"]
    assert rates["ppo_v1_s1"] == np.mean(
        [e["success"] for e in per_episode[("ppo_v1_s1", "random")]]
    )

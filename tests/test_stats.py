"""Statistics across seeds (training/stats.py): IQM, stratified bootstrap CIs, evaluation."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import scipy.stats
import yaml

from baselines.evaluation import evaluate
from cmg_gym.config import SlewConfig
from training.agents.loading import load_policy
from training.evaluation.stats import (
    EvalSpec,
    aggregate_runs,
    iqm,
    iqm_interval,
    seed_scores,
    seed_table,
)
from training.learning.train import train

# 3 seeds x 5 episodes; sorted: 0.0 0.1 0.2 | 0.2 0.3 0.4 0.5 0.5 0.6 0.6 0.7 0.8 | 0.9 0.9 1.0
SCORES = np.array([[0.1, 0.5, 0.9, 0.3, 0.7], [0.2, 0.4, 1.0, 0.0, 0.8], [0.6, 0.6, 0.2, 0.9, 0.5]])
SCORES_IQM = (0.2 + 0.3 + 0.4 + 0.5 + 0.5 + 0.6 + 0.6 + 0.7 + 0.8) / 9  # 3 cut from each end

# rliable 1.2.0 (arch 7.2.0, numpy 2.4.6, pandas 2.3.3) on SCORES:
#   np.random.seed(seed); rly.get_interval_estimates({"a": SCORES},
#       lambda x: np.array([metrics.aggregate_iqm(x)]), reps=reps)
RLIABLE = {
    (3, 2000): (0.34444444444444444, 0.6777777777777778),
    (0, 50000): (0.35555555555555557, 0.6888888888888889),
}


def test_iqm_is_the_trimmed_mean_of_all_scores():
    assert iqm(SCORES) == pytest.approx(SCORES_IQM, abs=1e-15)
    assert iqm(SCORES) == pytest.approx(scipy.stats.trim_mean(SCORES.ravel(), 0.25), abs=1e-15)
    rng = np.random.default_rng(0)
    other = rng.normal(size=(4, 37))
    assert iqm(other) == pytest.approx(scipy.stats.trim_mean(other.ravel(), 0.25), abs=1e-15)
    assert aggregate_runs({"a": SCORES}, reps=100)["a"]["iqm"] == pytest.approx(SCORES_IQM)


@pytest.mark.parametrize(("seed", "reps"), sorted(RLIABLE))
def test_interval_is_rliables(seed, reps):
    low, high = iqm_interval(SCORES, reps=reps, seed=seed)
    assert (low, high) == pytest.approx(RLIABLE[(seed, reps)], abs=1e-12)


def test_interval_is_the_stratified_percentile_bootstrap():
    """An independent loop: each replicate redraws the seeds of every episode."""
    rng = np.random.default_rng(3)
    scores = rng.normal(size=(3, 8))
    draws = np.random.RandomState(11)
    values = []
    for _ in range(300):
        pick = draws.choice(3, (3, 8))
        sample = np.array([[scores[pick[i, j], j] for j in range(8)] for i in range(3)])
        values.append(scipy.stats.trim_mean(sample.ravel(), 0.25))
    expected = np.percentile(values, [2.5, 97.5])
    assert iqm_interval(scores, reps=300, seed=11) == pytest.approx(tuple(expected), abs=1e-12)


def test_interval_contains_the_iqm_and_narrows_with_more_episodes():
    rng = np.random.default_rng(1)
    widths = []
    for episodes in (10, 40, 400):
        scores = rng.normal(size=(3, episodes))
        s = aggregate_runs({"a": scores}, reps=5000)["a"]
        assert s["iqm_ci_low"] < s["iqm"] < s["iqm_ci_high"]
        widths.append(s["iqm_ci_high"] - s["iqm_ci_low"])
    assert widths[0] > 1.5 * widths[1] > 1.5 * 1.5 * widths[2]
    # a wider confidence gives a wider interval
    scores = rng.normal(size=(3, 40))
    narrow, wide = (iqm_interval(scores, 2000, c, seed=0) for c in (0.5, 0.95))
    assert wide[0] < narrow[0] < narrow[1] < wide[1]


def test_reproducible_with_a_fixed_seed():
    rng = np.random.default_rng(2)
    scores = {"a": rng.normal(size=(3, 20)), "b": rng.normal(size=(5, 20))}
    first = aggregate_runs(scores, reps=3000, seed=4)
    assert aggregate_runs(scores, reps=3000, seed=4) == first
    assert aggregate_runs(scores, reps=3000, seed=5)["a"]["iqm_ci_low"] != first["a"]["iqm_ci_low"]
    # an agent's interval does not depend on the other agents in the call
    assert aggregate_runs({"b": scores["b"]}, reps=3000, seed=4)["b"] == first["b"]


def test_per_seed_numbers():
    s = aggregate_runs({"a": SCORES}, reps=200, seed=0)["a"]
    means = [0.5, 0.48, 0.56]
    assert s["seed_means"] == pytest.approx(means)
    assert s["seed_means_median"] == pytest.approx(0.5)
    assert (s["seed_means_min"], s["seed_means_max"]) == pytest.approx((0.48, 0.56))
    assert (s["n_seeds"], s["n_episodes"], s["reps"], s["confidence"]) == (3, 5, 200, 0.95)


def test_one_seed_gives_a_zero_width_interval():
    s = aggregate_runs({"a": SCORES[:1]}, reps=500)["a"]
    assert s["iqm_ci_low"] == s["iqm_ci_high"] == pytest.approx(iqm(SCORES[:1]))


def test_seed_table():
    stats = aggregate_runs({"sac": SCORES, "ppo": SCORES[:2]}, reps=2000, seed=3)
    table = seed_table(stats, fmt="{:.2f}")
    lines = table.splitlines()
    assert lines[0] == "| agent | seeds | IQM [95% CI] | per-seed values |"
    assert lines[2] == "| sac | 3 | 0.51 [0.34, 0.68] | 0.50, 0.48, 0.56 |"
    assert lines[3].startswith("| ppo | 2 * | ")
    assert "fewer than 3 seeds" in lines[-1]
    assert "fewer" not in seed_table({"sac": stats["sac"]})


def test_bad_scores_give_clear_errors():
    with pytest.raises(ValueError, match="n_seeds, n_episodes"):
        aggregate_runs({"a": np.zeros(5)})
    with pytest.raises(ValueError, match="finite"):
        aggregate_runs({"a": np.array([[0.0, np.nan]])})
    with pytest.raises(ValueError, match="no agent"):
        aggregate_runs({})
    with pytest.raises(ValueError, match="reps"):
        iqm_interval(SCORES, reps=0)
    with pytest.raises(ValueError, match="confidence"):
        iqm_interval(SCORES, confidence=1.0)
    with pytest.raises(ValueError, match="episodes"):
        EvalSpec("paper", 0)
    with pytest.raises(ValueError, match="scenario"):
        EvalSpec("paper", 2, env_kwargs={"scenario": "random"})


ENV_KWARGS = {"scenario": "paper_yaw_offset", "horizon": 10.0}


def _run(tmp: Path, seed: int, horizon: float = 10.0) -> Path:
    hp = {
        "n_timesteps": 256,
        "policy": "MlpPolicy",
        "n_envs": 2,
        "normalize": "dict(norm_obs=True, norm_reward=False)",
        "n_steps": 64,
        "batch_size": 64,
        "n_epochs": 1,
        "policy_kwargs": "dict(net_arch=[8, 8])",
        "env_kwargs": {**ENV_KWARGS, "horizon": horizon},
    }
    config = tmp / f"ppo_{seed}_{horizon:g}.yml"
    config.write_text(yaml.safe_dump({"CMGSlew-v0": hp}))
    out = tmp / f"run_{seed}_{horizon:g}"
    train("ppo", config=config, seed=seed, out=out, eval_episodes=2, progress=False, command="t")
    return out


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> list[Path]:
    tmp = tmp_path_factory.mktemp("seeds")
    return [_run(tmp, seed) for seed in (0, 1)]


def test_seed_scores_evaluates_each_run_on_the_same_episodes(runs):
    spec = EvalSpec("paper_yaw_offset", episodes=3, seed=5)
    scores = seed_scores(runs, spec)
    assert set(scores) == {
        "success",
        "final_error_deg",
        "min_singularity_measure",
        "final_gimbal_drift_deg",
    }
    for values in scores.values():
        assert values.shape == (2, 3)
    assert set(np.unique(scores["success"])) <= {0.0, 1.0}
    config = SlewConfig(scenario="paper_yaw_offset", horizon=10.0)
    for k, run in enumerate(runs):
        result = evaluate(
            load_policy(run, config), "paper_yaw_offset", 3, 5, env_kwargs={"horizon": 10.0},
            progress=False,
        )  # fmt: skip
        errors = [e["final_error_deg"] for e in result.episodes]
        assert scores["final_error_deg"][k].tolist() == errors
    assert not np.array_equal(scores["final_error_deg"][0], scores["final_error_deg"][1])
    paper = seed_scores(runs, EvalSpec("paper", episodes=1), metrics=["episode_return"])
    assert paper["episode_return"].shape == (2, 1)
    assert aggregate_runs({"ppo": scores["final_error_deg"]}, reps=500)["ppo"]["n_seeds"] == 2


def test_seed_scores_refuses_runs_of_different_envs(runs, tmp_path):
    other = _run(tmp_path, 2, horizon=12.0)
    with pytest.raises(ValueError, match="not seeds of one agent"):
        seed_scores([*runs, other], EvalSpec("paper", episodes=1))
    with pytest.raises(ValueError, match="unknown 'nope'"):
        seed_scores(runs, EvalSpec("paper", episodes=1), metrics=["nope"])
    with pytest.raises(ValueError, match="no run"):
        seed_scores([], EvalSpec("paper", episodes=1))

"""cmg-gym benchmark: the families x levels grid, its outputs and the where-it-breaks summary."""

from __future__ import annotations

import json

import gymnasium as gym
import pytest
from stable_baselines3 import PPO

import baselines  # noqa: F401  (registers CMGSteering-v0)
from baselines.evaluation import evaluate
from baselines.families import CLASSICAL, FAMILIES
from baselines.policies import make_policy
from cmg_gym.cli import main
from cmg_gym.config import SlewConfigV1, make_config
from training.agents.format import model_exporter
from training.evaluation.benchmark import (
    DEFAULT_SEED,
    METRICS,
    _policies,
    agent_wins,
    benchmark,
    classical_spec,
    run_level,
    where_it_breaks,
)
from training.evaluation.report import win_bars_text
from training.evaluation.results import win_bars

# Two cheap families: one of task features on paper_yaw_offset, one of reset options.
TWO = ("sensing", "yaw_offset")


def test_quick_run_writes_json_markdown_and_figures(tmp_path):
    out, figs, path = tmp_path / "out", tmp_path / "figs", tmp_path / "b.json"
    report = benchmark(
        TWO, classical=("reference", "gsr"), agents=False, quick=True, out=out,
        figures_dir=figs, json_path=path, progress=False, command="test",
    )  # fmt: skip
    data = json.loads(path.read_text())
    assert data["episodes"] == 4 and data["seed"] == DEFAULT_SEED and data["quick"] is True
    assert list(data["families"]) == list(TWO)
    assert list(data["policies"]) == ["reference", "gsr"]
    grid = {(r["policy"], r["family"], r["level"]) for r in data["results"]}
    assert grid == {
        (p, f, lv) for p in ("reference", "gsr") for f in TWO for lv in FAMILIES[f].quick_levels
    }
    for r in data["results"]:
        assert r["status"] == "ok", r["error"]
        assert r["env_id"] == "CMGSlew-v1"
        assert len(r["episode_success"]) == 4
        assert r["success_rate"] == sum(r["episode_success"]) / 4
        for _, key in METRICS:
            assert key in r
        assert 0 <= r["min_singularity_measure_min"] <= r["min_singularity_measure_median"]
    for name in ("reference", "gsr"):
        assert data["policies"][name]["wall_time_s"] > 0
        assert set(data["where_it_breaks"]["by_policy"][name]) == set(TWO)
    assert data["where_it_breaks"] == json.loads(json.dumps(report["where_it_breaks"]))

    text = (out / "BENCHMARK.md").read_text()
    for heading in ("## Findings", "## Where each policy breaks", "## Protocol", *TWO):
        assert heading in text
    for f in TWO:
        png = figs / f"benchmark_{f}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert f"](../figs/benchmark_{f}.png)" in text
        # One table row per policy, one cell per quick level.
        header = next(
            line
            for line in text.splitlines()
            if line.startswith("| policy | ") and FAMILIES[f].parameter in line
        )
        assert header.count(" = ") == len(FAMILIES[f].quick_levels)
    r = next(
        r
        for r in data["results"]
        if (r["policy"], r["family"], r["level"]) == ("gsr", "sensing", 0.0)
    )
    assert f"| {100 * r['success_rate']:.0f}% / " in text


@pytest.mark.parametrize("family", list(FAMILIES))
def test_level_zero_is_the_nominal_env(family):
    # The benchmark's level 0 must be exactly a plain evaluate of the nominal task: the
    # family's scenario and base kwargs, no task feature, no reset options.
    fam = FAMILIES[family]
    level = fam.levels[0]
    config = make_config(SlewConfigV1, {"scenario": fam.scenario, **fam.base_kwargs})
    for name in ("reference", "gsr"):
        entry = run_level(classical_spec(name), fam, level, 3, DEFAULT_SEED)
        plain = evaluate(
            make_policy(name, config), fam.scenario, 3, DEFAULT_SEED,
            env_kwargs=fam.base_kwargs, progress=False, env_id="CMGSlew-v1",
        )  # fmt: skip
        assert entry["status"] == "ok", entry["error"]
        assert entry["aggregate"] == plain.aggregate
        assert entry["episode_success"] == [e["success"] for e in plain.episodes]


def test_a_steering_agent_acts_in_its_own_env(tmp_path):
    agent = tmp_path / "steer"
    agent.mkdir()
    model = PPO("MlpPolicy", gym.make("CMGSteering-v0"), seed=0, device="cpu")
    model_exporter("ppo", "CMGSteering-v0", {"scenario": "random"}, None, None)(model, agent)
    report = benchmark(
        ["disturbance"], [str(agent)], classical=("gsr",), agents=False, episodes=2,
        out=None, progress=False,
    )  # fmt: skip
    rows = [r for r in report["results"] if r["policy"] == "steer"]
    assert [r["level"] for r in rows] == list(FAMILIES["disturbance"].levels)
    for r in rows:
        assert r["status"] == "ok", r["error"]
        assert r["env_id"] == "CMGSteering-v0"
    # Allowed to differ from its training env in exactly what the family sets.
    assert rows[0]["env_mismatch"] == ["max_yaw_offset_deg"]
    assert rows[1]["env_mismatch"] == ["disturbance", "max_yaw_offset_deg"]
    assert report["policies"]["steer"]["kind"] == "agent"


def test_an_agent_trained_over_task_features_acts_in_each_levels_env(tmp_path):
    """A student trained over faults and other families' features is evaluated at every
    family level in that level's env, as the classical policies are (not refused for the
    features it was trained over, and not left with them at the nominal level)."""
    agent = tmp_path / "student"
    agent.mkdir()
    trained = {"scenario": "paper_yaw_offset", "max_yaw_offset_deg": 120.0,
               "fault": {"probability": 1.0, "time_min": 0.0, "time_max": 150.0}}  # fmt: skip
    model = PPO("MlpPolicy", gym.make("CMGSlew-v1", **trained), seed=0, device="cpu")
    model_exporter("ppo", "CMGSlew-v1", trained, None, None)(model, agent)
    report = benchmark(
        ["sensing", "fault"], [str(agent)], classical=("gsr",), agents=False, episodes=2,
        out=None, progress=False,
    )  # fmt: skip
    rows = {(r["family"], r["level"]): r for r in report["results"] if r["policy"] == "student"}
    assert all(r["status"] == "ok" for r in rows.values()), [r["error"] for r in rows.values()]
    assert "fault" not in rows[("sensing", 0.0)]["env_kwargs"]
    assert rows[("fault", 30.0)]["env_kwargs"]["fault"]["time_min"] == 120.0


def test_bad_family_or_policy_is_a_clear_error(tmp_path):
    with pytest.raises(ValueError, match=r"family: unknown \['nope'\]; known: model_uncertainty"):
        benchmark(["nope"], agents=False, out=None, progress=False)
    with pytest.raises(ValueError, match="not a classical policy .*, nor an existing agent"):
        benchmark(TWO, ["gsr_typo"], agents=False, out=None, progress=False)
    with pytest.raises(ValueError, match="'x' is not a classical policy"):
        benchmark(TWO, classical=("x",), agents=False, out=None, progress=False)
    with pytest.raises(ValueError, match="episodes: must be an integer >= 1"):
        benchmark(TWO, agents=False, episodes=0, out=None, progress=False)
    # The command prints the message instead of a traceback.
    assert main(["benchmark", "--family", "nope", "--out", str(tmp_path)]) == 2


def test_a_policy_that_raises_is_a_failed_result():
    # No plan exists for the paper's 150 deg slew in 50 s: the reference cannot act there.
    fam = FAMILIES["agile"]
    assert fam.levels[-1] == 50.0
    entry = run_level(classical_spec("reference"), fam, 50.0, 2, DEFAULT_SEED)
    assert entry["status"] == "failed"
    assert "RuntimeError: optimize: none of" in entry["error"]
    assert entry["success_rate"] is None


def _entry(policy, family, level, success, error=0.1, measure=0.3, status="ok"):
    return {
        "policy": policy, "family": family, "level": level, "status": status,
        "success_rate": success if status == "ok" else None,
        "final_error_deg_median": error if status == "ok" else None,
        "min_singularity_measure_min": measure if status == "ok" else None,
    }  # fmt: skip


def test_where_it_breaks_on_a_hand_made_result():
    report = {
        "families": {"f": {"levels": [0.0, 1.0, 2.0, 3.0]}, "g": {"levels": [150.0, 100.0, 50.0]}},
        "policies": {
            "a": {"kind": "classical"},
            "b": {"kind": "classical"},
            "rl": {"kind": "agent"},
        },
        "results": [
            # a: dips at 1, recovers at 2 (the first drop counts), below 50% at 3
            *(
                _entry("a", "f", lv, s)
                for lv, s in ((0.0, 1.0), (1.0, 0.95), (2.0, 1.0), (3.0, 0.4))
            ),
            # b: exactly 50% is not below 50%; raises at 3 (counts as 0%)
            *(_entry("b", "f", lv, s) for lv, s in ((0.0, 1.0), (1.0, 1.0), (2.0, 0.5))),
            _entry("b", "f", 3.0, None, status="failed"),
            # rl: never breaks on f, with worse pointing than a at 3
            *(_entry("rl", "f", lv, 1.0, error=0.2) for lv in (0.0, 1.0, 2.0, 3.0)),
            # on g, the agile order (150 first): a holds everywhere, b breaks at 100
            *(_entry("a", "g", lv, 1.0) for lv in (150.0, 100.0, 50.0)),
            *(_entry("b", "g", lv, s) for lv, s in ((150.0, 1.0), (100.0, 0.0), (50.0, 0.0))),
            # rl beats b at 100 with equal pointing and a larger margin; not a (100%)
            *(
                _entry("rl", "g", lv, s, measure=0.4)
                for lv, s in ((150.0, 1.0), (100.0, 0.6), (50.0, 0.2))
            ),
        ],
    }
    breaks = where_it_breaks(report)
    by = breaks["by_policy"]
    assert by["a"]["f"] == {"below_100_level": 1.0, "below_50_level": 3.0, "failed_levels": []}
    assert by["b"]["f"] == {"below_100_level": 2.0, "below_50_level": 3.0, "failed_levels": [3.0]}
    assert by["rl"]["f"] == {"below_100_level": None, "below_50_level": None, "failed_levels": []}
    assert by["a"]["g"]["below_100_level"] is None
    assert by["b"]["g"] == {"below_100_level": 100.0, "below_50_level": 100.0, "failed_levels": []}
    assert by["rl"]["g"]["below_100_level"] == 100.0 and by["rl"]["g"]["below_50_level"] == 50.0
    # Only f makes every classical policy fail some episodes; both at once only at 3 (a
    # recovers at 2).
    assert breaks["every_classical_fails"] == [
        {"family": "f", "first_level_all_below_100": 3.0, "policies": {"a": 1.0, "b": 2.0}}
    ]
    # On f at 3, rl has more success than a (0.4) and b (raised) but worse pointing than a;
    # at 1 and 2 it ties one of them at 100%. On g every level has a at 100%.
    wins = agent_wins(report)
    assert wins["wins"] == []
    assert [
        (w["family"], w["level"], w["worse_pointing_or_margin_than"]) for w in wins["success_only"]
    ] == [("f", 3.0, ["a"])]
    # Without a, rl beats every classical policy (b) on g at 100 and 50.
    report["policies"].pop("a")
    report["results"] = [r for r in report["results"] if r["policy"] != "a"]
    wins = agent_wins(report)
    assert [(w["family"], w["level"]) for w in wins["wins"]] == [
        ("f", 3.0),
        ("g", 100.0),
        ("g", 50.0),
    ]
    assert where_it_breaks(report)["every_classical_fails"][1]["family"] == "g"


def test_win_bars_are_what_agent_wins_asks():
    # f: a holds 100% at 0 (no bar there); at 1 a has the success, b the pointing and the
    # margin while failing; c raises. g: every classical policy at 100%, no bar.
    report = {
        "families": {"f": {"levels": [0.0, 1.0]}, "g": {"levels": [0.0]}},
        "policies": {
            "a": {"kind": "classical"},
            "b": {"kind": "classical"},
            "c": {"kind": "classical"},
            "rl": {"kind": "agent"},
        },  # fmt: skip
        "results": [
            _entry("a", "f", 0.0, 1.0),
            _entry("b", "f", 0.0, 0.9),
            _entry("a", "f", 1.0, 0.6, error=0.5, measure=0.01),
            _entry("b", "f", 1.0, 0.0, error=0.2, measure=0.4),
            _entry("c", "f", 1.0, None, status="failed"),
            _entry("a", "g", 0.0, 1.0),
            _entry("b", "g", 0.0, 1.0),
        ],  # fmt: skip
    }
    assert win_bars(report) == [{
        "family": "f", "level": 1.0, "success_above": 0.6, "success_by": "a",
        "median_error_at_most": 0.2, "median_error_by": "b", "min_m_at_least": 0.4,
        "min_m_by": "b", "min_m_by_success": 0.0, "raised": ["c"],
    }]  # fmt: skip
    # exactly at the bars (and a hair above on success) is a win; a hair short of any bar
    # is not
    for error, measure, success, won in (
        (0.2, 0.4, 0.65, True), (0.2001, 0.4, 0.65, False), (0.2, 0.3999, 0.65, False),
        (0.2, 0.4, 0.6, None),
    ):  # fmt: skip
        report["results"] = [r for r in report["results"] if r["policy"] != "rl"]
        report["results"].append(_entry("rl", "f", 1.0, success, error=error, measure=measure))
        wins = agent_wins(report)
        assert (len(wins["wins"]), len(wins["success_only"])) == {
            True: (1, 0),
            False: (0, 1),
            None: (0, 0),
        }[won], (error, measure, success)
    text = "\n".join(win_bars_text(report))
    assert "| f | 1 | 60% (a; raised: c) | 0.2 (b) | 0.4 (b, 0% success) |" in text
    report["results"] = [r for r in report["results"] if r["level"] != 1.0]
    assert win_bars(report) == [] and win_bars_text(report) == []


def test_default_exclusions_and_explicit_policies():
    # The default run leaves reference_replan out where it re-plans without end; naming it
    # with --policy runs it everywhere, at the default set's place.
    default = {s.name: s for s in _policies(None, False, None, False)}
    assert list(default) == list(CLASSICAL)
    assert set(default["reference_replan"].excluded) == {"sensing", "fault", "gimbal_motor"}
    assert not default["reference"].excluded
    named = _policies(None, False, ["reference_replan"], False)
    assert [s.name for s in named] == list(CLASSICAL)
    assert named[1].name == "reference_replan" and not named[1].excluded
    # So does an explicit classical list (the Python API's).
    assert not _policies(("reference_replan",), False, None, False)[0].excluded

    quick = [s.name for s in _policies(None, None, ["sr"], True)]
    assert quick == ["reference", "gsr", "gsr_tuned", "sr"]


def test_levels_no_policy_solves():
    report = {
        "families": {"f": {"levels": [0.0, 1.0, 2.0]}},
        "policies": {"a": {"kind": "classical"}, "rl": {"kind": "agent"}},
        "results": [
            _entry("a", "f", 0.0, 1.0), _entry("a", "f", 1.0, 0.0), _entry("a", "f", 2.0, 0.0),
            _entry("rl", "f", 0.0, 0.0), _entry("rl", "f", 1.0, 0.05),
            _entry("rl", "f", 2.0, None, status="failed"),
        ],
    }  # fmt: skip
    assert where_it_breaks(report)["no_success_levels"] == [{"family": "f", "level": 2.0}]


def test_plot_lines_group_agents_by_seed_but_not_classical_policies():
    from training.evaluation.plots import seed_groups

    names = ["pinv", "ppo_v1_s0", "sac", "ppo_v1_s1", "sac_s1", "sac_residual", "reference_s1"]
    kinds = {n: "agent" for n in names} | {"pinv": "classical", "reference_s1": "classical"}
    assert seed_groups(names, kinds) == {
        "pinv": ["pinv"],
        "ppo_v1": ["ppo_v1_s0", "ppo_v1_s1"],
        "sac": ["sac", "sac_s1"],
        "sac_residual": ["sac_residual"],
        "reference_s1": ["reference_s1"],
    }


def test_the_gimbal_motor_family_limits_the_motor_torque():
    # Level 0 is the ideal servo (checked above); the others give each gimbal its inertia
    # and a motor limited to the level's torque, and a weak motor breaks the local law.
    fam = FAMILIES["gimbal_motor"]
    env = gym.make("CMGSlew-v1", scenario=fam.scenario, **fam.kwargs(5.0))
    actuator = env.unwrapped.config.actuator
    assert (actuator.gimbal_inertia, actuator.max_gimbal_torque) == (0.5, 5.0)
    strong = run_level(classical_spec("pinv"), fam, 30.0, 2, DEFAULT_SEED)
    weak = run_level(classical_spec("pinv"), fam, 2.0, 2, DEFAULT_SEED)
    assert strong["success_rate"] == 1.0 and weak["success_rate"] == 0.0


def test_a_family_whose_levels_are_not_monotonic_is_drawn_in_order(tmp_path, monkeypatch):
    import matplotlib.pyplot as plt

    from training.evaluation.plots import plot_family

    levels = [0.0, 30.0, 10.0, 5.0]
    report = {
        "episodes": 2,
        "seed": 0,
        "families": {"m": {"levels": levels, "parameter": "u (N m)"}},
        "policies": {"a": {"kind": "classical"}},
        "results": [_entry("a", "m", lv, s) for lv, s in zip(levels, (1, 1, 0.5, 0), strict=True)],
    }
    seen = {}
    real_savefig = plt.Figure.savefig

    def keep(fig, *args, **kwargs):
        ax = fig.axes[1]
        seen["ticks"] = list(ax.get_xticks())
        seen["labels"] = [t.get_text() for t in ax.get_xticklabels()]
        seen["x"] = list(fig.axes[0].lines[0].get_xdata())
        return real_savefig(fig, *args, **kwargs)

    monkeypatch.setattr(plt.Figure, "savefig", keep)
    plot_family(report, "m", tmp_path / "m.png")
    assert seen["ticks"] == [0.0, 1.0, 2.0, 3.0] == seen["x"]
    assert seen["labels"] == ["0", "30", "10", "5"]

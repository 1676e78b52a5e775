"""The one registry of classical policy names: every command accepts the same names (or
refuses them with the same reason), gsr_tuned's gains, and ``cmg-gym evaluate --family
--level`` giving one benchmark cell's numbers."""

from __future__ import annotations

import json

import pytest

from baselines import cli_evaluate
from baselines.families import CLASSICAL, FAMILIES, TUNED_GAINS, classical_policy
from baselines.policies import POLICY_NAMES, RegulatorPolicy, make_policy
from baselines.registry import (
    POLICIES,
    PolicyEntry,
    policy_names,
    register_policy,
    unknown_policy_reason,
)
from cmg_gym.cli import main
from cmg_gym.config import SlewConfig
from training.evaluation.benchmark import (
    CLASSICAL_DESCRIPTIONS,
    DEFAULT_EXCLUSIONS,
    DEFAULT_SEED,
    benchmark,
    classical_spec,
    resolve_policy,
    run_level,
)
from training.evaluation.compare import compare

CONFIG = SlewConfig()


# -- one benchmark cell through `cmg-gym evaluate` ------------------------------------------------


@pytest.mark.parametrize(
    ("name", "family", "index", "chunk"),
    [
        ("gsr_tuned", "disturbance", 3, None),  # the cell: 3 N m, the tuned gains
        ("gsr", "yaw_offset", 3, 1),  # reset options (+-90 deg), one episode per chunk
        ("gsr_tuned", "agile", 1, 1),  # a 100 s slew: horizon and momentum budget, chunked
    ],
)
def test_evaluate_reproduces_a_benchmark_cell(tmp_path, name, family, index, chunk) -> None:
    fam = FAMILIES[family]
    level = fam.levels[index]
    episodes = 2
    entry = run_level(classical_spec(name), fam, level, episodes, DEFAULT_SEED)
    assert entry["status"] == "ok", entry["error"]
    path = tmp_path / "cell.json"
    argv = ["evaluate", "--policy", name, "--family", family, "--level", str(index)]
    argv += ["--episodes", str(episodes), "--json", str(path), "--no-progress"]
    if chunk is not None:
        argv += ["--chunk-episodes", str(chunk)]
    assert main(argv) == 0
    data = json.loads(path.read_text())
    # The benchmark's own numbers, exactly (both through JSON: floats round-trip exactly).
    assert data["aggregate"] == json.loads(json.dumps(entry["aggregate"]))
    assert [e["success"] for e in data["episodes"]] == entry["episode_success"]
    assert data["env_id"] == entry["env_id"] == "CMGSlew-v1"
    assert data["seed"] == entry["seed"] == DEFAULT_SEED
    assert data["scenario"] == fam.scenario
    assert (data["family"], data["level"], data["level_index"]) == (family, level, index)


def test_the_tuned_gains_change_the_cell(tmp_path) -> None:
    # gsr_tuned on disturbance 3 N m is not gsr there: the cell above sees the gains.
    fam = FAMILIES["disturbance"]
    tuned = run_level(classical_spec("gsr_tuned"), fam, 3.0, 2, DEFAULT_SEED)
    plain = run_level(classical_spec("gsr"), fam, 3.0, 2, DEFAULT_SEED)
    assert (
        tuned["aggregate"]["final_error_deg_median"] != plain["aggregate"]["final_error_deg_median"]
    )


# -- gsr_tuned's gains ---------------------------------------------------------------------------


def test_gsr_tuned_has_the_paper_gains_alone_and_a_levels_gains_on_a_family() -> None:
    alone = make_policy("gsr_tuned", CONFIG)
    assert isinstance(alone, RegulatorPolicy) and alone.name == "gsr"
    assert (alone.k, alone.k1, alone.momentum_fraction) == (0.02, 0.1, 0.35)  # the paper's
    on = make_policy("gsr_tuned", CONFIG, family="disturbance", level=3.0)
    assert (on.k, on.k1, on.momentum_fraction) == (0.08, 0.4, 0.35)
    assert TUNED_GAINS["disturbance"] == {"k": 0.08, "k1": 0.4}
    # agile scales the budget with the maneuver time: 0.35 * 150 / 100
    assert make_policy(
        "gsr_tuned", CONFIG, family="agile", level=100.0
    ).momentum_fraction == pytest.approx(0.525)
    # the caller's arguments win over the level's
    assert make_policy("gsr_tuned", CONFIG, family="disturbance", level=3.0, k=0.05).k == 0.05
    # the benchmark's builder is the same one
    cell = classical_policy("gsr_tuned", FAMILIES["actuator"], 4.0, "CMGSlew-v1")
    assert (cell.k, cell.k1) == (0.02, 0.2)


def test_evaluate_prints_the_gains_it_ran(capsys) -> None:
    argv = ["evaluate", "--policy", "gsr_tuned", "--episodes", "1", "--no-progress"]
    assert main([*argv, "--env-kwarg", "horizon=1"]) == 0
    assert "gsr_tuned: k 0.02, k1 0.1, momentum_fraction 0.35" in capsys.readouterr().out


# -- one set of names, one reason ----------------------------------------------------------------


def test_every_command_reads_the_registry() -> None:
    assert POLICY_NAMES == tuple(POLICIES) == policy_names()
    assert CLASSICAL == policy_names("benchmark")
    assert "gsr_tuned" in POLICY_NAMES and "gsr_tuned" not in policy_names("compare")
    for name in POLICY_NAMES:
        assert resolve_policy(name).description == POLICIES[name].description
        assert CLASSICAL_DESCRIPTIONS[name] == POLICIES[name].description
        assert "\n" not in POLICIES[name].description


def test_an_unknown_name_is_refused_with_the_same_reason(tmp_path, capsys) -> None:
    reason = unknown_policy_reason("gsr_typo")
    assert "known: reference, " in reason and "gsr_tuned" in reason
    with pytest.raises(ValueError) as made:
        make_policy("gsr_typo", CONFIG)
    assert str(made.value) == f"policy: {reason}"
    with pytest.raises(ValueError) as spec:
        classical_spec("gsr_typo")
    assert str(spec.value) == f"policy: {reason}"
    with pytest.raises(ValueError) as bench:
        benchmark(["sensing"], ["gsr_typo"], agents=False, out=None, progress=False)
    assert str(bench.value).startswith(f"policy: {reason}, ")
    out = tmp_path / "cmp"
    with pytest.raises(ValueError) as compared:
        compare(out=out, episodes=1, agents=[], classical=("reference", "gsr_typo"))
    assert str(compared.value) == f"policy: {reason}"
    assert not out.exists()  # refused before any work
    assert main(["evaluate", "--policy", "gsr_typo", "--no-progress"]) == 2
    assert f"policy: {reason}, and no policy loader accepted it" in capsys.readouterr().err
    assert main(["compare", "--policy", "gsr_typo", "--out", str(out), "--no-progress"]) == 2
    assert f"policy: {reason}" in capsys.readouterr().err
    assert not out.exists()


def test_a_registered_entry_runs_by_name_everywhere(monkeypatch) -> None:
    def build(config, family, level, **kwargs):
        return RegulatorPolicy(config, "sda", k=0.03 if family is None else 0.04, **kwargs)

    entry = PolicyEntry("toy_regulator", "a test entry", build, benchmark=False)
    monkeypatch.setitem(POLICIES, entry.name, entry)
    assert make_policy("toy_regulator", CONFIG).k == 0.03
    assert make_policy("toy_regulator", CONFIG, family="fault", level=30.0).k == 0.04
    assert classical_spec("toy_regulator").description == "a test entry"
    policy, label = cli_evaluate.load_policy("toy_regulator", CONFIG)
    assert label == "toy_regulator" and policy.k == 0.03
    assert "\n  toy_regulator: a test entry" in cli_evaluate.policies_epilog()  # --help
    assert "toy_regulator" in policy_names("compare")
    assert "toy_regulator" not in policy_names("benchmark")
    # entries registered after import: a residual agent's base and an imitation expert too
    from training.agents.residual import make_base_policy
    from training.learning.imitation import ImitationConfig

    assert make_base_policy("toy_regulator", CONFIG).k == 0.03
    assert ImitationConfig(expert="toy_regulator").expert == "toy_regulator"
    with pytest.raises(ValueError, match="policy 'toy_regulator' is already registered"):
        register_policy(entry)
    with pytest.raises(ValueError, match="description of 'x': expected one non-empty line"):
        PolicyEntry("x", "two\nlines", build)


# -- family and level refusals -------------------------------------------------------------------


def test_make_policy_refuses_a_bad_family_or_level() -> None:
    with pytest.raises(ValueError, match=r"^level: given without a family \(.*disturbance"):
        make_policy("gsr_tuned", CONFIG, level=3.0)
    with pytest.raises(ValueError, match="^family: unknown 'nope'; known: model_uncertainty"):
        make_policy("gsr_tuned", CONFIG, family="nope", level=3.0)
    with pytest.raises(ValueError, match=r"^level: family disturbance needs a level \(constant"):
        make_policy("gsr_tuned", CONFIG, family="disturbance")
    with pytest.raises(ValueError, match="^level: expected a finite number, got nan"):
        make_policy("gsr_tuned", CONFIG, family="disturbance", level=float("nan"))
    with pytest.raises(ValueError, match="^level: agile's maneuver time must be > 0 s"):
        make_policy("gsr_tuned", CONFIG, family="agile", level=0.0)


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (
            ["--family", "nope", "--level", "0"],
            "--family: unknown 'nope'; known: model_uncertainty",
        ),
        (
            ["--family", "disturbance", "--level", "5"],
            "--level: index 5 out of range; disturbance's levels (constant torque d (N m)): "
            "0 -> 0, 1 -> 1, 2 -> 2, 3 -> 3, 4 -> 5",
        ),
        (["--family", "disturbance", "--level", "-1"], "--level: index -1 out of range"),
        (["--level", "3"], "--level: needs --family (one of model_uncertainty, "),
        (["--family", "disturbance"], "--level: --family disturbance needs a level index"),
        (
            ["--family", "disturbance", "--level", "3", "--scenario", "random"],
            "--scenario: --family disturbance runs scenario 'paper_yaw_offset', got 'random'",
        ),
        (
            ["--family", "yaw_offset", "--level", "1", "--yaw-offsets-deg", "5"],
            "--yaw-offsets-deg: not with --family",
        ),
    ],
)
def test_evaluate_refuses_a_bad_family_or_level(tmp_path, capsys, extra, message) -> None:
    path = tmp_path / "e.json"
    argv = ["evaluate", "--policy", "gsr_tuned", *extra, "--json", str(path), "--no-progress"]
    assert main(argv) == 2
    assert message in capsys.readouterr().err
    assert not path.exists()


def test_evaluate_refuses_a_family_for_an_agent(tmp_path, capsys) -> None:
    agent = tmp_path / "agent"
    agent.mkdir()
    argv = ["evaluate", "--policy", str(agent), "--family", "fault", "--level", "1"]
    assert main([*argv, "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "--family: only for a classical policy; " + unknown_policy_reason(str(agent)) in err
    assert "cmg-gym benchmark --policy PATH --family NAME" in err


def test_min_time_runs_an_agile_cell_by_name_and_only_agile_by_default():
    entry = run_level(classical_spec("min_time"), FAMILIES["agile"], 75.0, 2, DEFAULT_SEED)
    assert entry["status"] == "ok" and entry["success_rate"] == 1.0
    # It tracks the 75 s plan of the level, not the paper's 150 s one.
    policy = make_policy("min_time", SlewConfig(scenario="paper"), family="agile", level=75.0)
    assert policy.maneuver_time == 75.0
    assert make_policy("min_time", SlewConfig(scenario="paper")).maneuver_time == 150.0
    excluded = DEFAULT_EXCLUSIONS["min_time"]
    assert "agile" not in excluded and set(excluded) == set(FAMILIES) - {"agile"}


def test_the_benchmark_report_states_the_agile_limits():
    from training.evaluation.report import _agile_limits_text

    text = "\n".join(_agile_limits_text())
    for level in FAMILIES["agile"].levels:
        assert f"| {level:g} | yes |" in text, level  # every shipped level is feasible
    assert "| paper | 0.64 |" in text

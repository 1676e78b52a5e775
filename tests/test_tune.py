"""``cmg-gym tune`` (training/tune.py): search, storage, resume, pruning, best config."""

from __future__ import annotations

import json
import os
import socket
from pathlib import Path

import numpy as np
import optuna
import pytest
import yaml

from cmg_gym.cli import main
from training.agents.format import ALGOS
from training.learning.train import (
    TrainSpec,
    default_config_path,
    read_config,
    read_env_config,
    train,
)
from training.learning.tune import (
    default_space_path,
    read_space,
    sample_params,
    trial_hyperparams,
    trial_report_callback,
    tune,
    tune_on_ray,
)

ENV_ID = "CMGSlew-v0"
TINY = {
    "n_timesteps": 4096,
    "policy": "MlpPolicy",
    "n_envs": 2,
    "normalize": "dict(norm_obs=True, norm_reward=True)",
    "n_steps": 64,
    "batch_size": 64,
    "n_epochs": 2,
    "learning_rate": "lin_3e-4",
    "policy_kwargs": "dict(net_arch=dict(pi=[8, 8], vf=[8, 8]), log_std_init=-0.5)",
    "env_kwargs": {"scenario": "paper_yaw_offset", "horizon": 10.0},
}
SPACE = {
    "ppo": {
        "learning_rate": {"float": [1.0e-4, 1.0e-3], "log": True},
        "gamma": {"choices": [0.99, 0.995]},
        "n_steps": {"choices": [64, 128]},
        "batch_size": {"choices": [64, 128]},
        "gae_lambda": {"choices": [0.95, 0.98]},
        "ent_coef": {"float": [1.0e-8, 1.0e-3], "log": True},
        "clip_range": {"choices": [0.1, 0.2]},
        "net_width": {"choices": [8, 16]},
    }
}
RUN = {"timesteps": 1024, "eval_every": 256, "eval_episodes": 4}


def _write(path: Path, data: dict) -> Path:
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict[str, Path]:
    tmp = tmp_path_factory.mktemp("tune")
    return {
        "config": _write(tmp / "tiny.yml", {ENV_ID: TINY}),
        "space": _write(tmp / "tune_tiny.yml", SPACE),
        "out": tmp / "study",
    }


@pytest.fixture(scope="module")
def study(files) -> dict:
    """Two trials of two seeds each through the CLI, into the default SQLite storage."""
    out = files["out"]
    argv = ["tune", "--algo", "ppo", "--config", str(files["config"]), "--trials", "2",
            "--seeds", "2", "--timesteps", "1024", "--eval-every", "256", "--eval-episodes",
            "4", "--space", str(files["space"]), "--out", str(out), "--sampler", "random",
            "--sampler-seed", "0", "--json", str(out / "summary.json")]  # fmt: skip
    assert main(argv) == 0
    return json.loads((out / "summary.json").read_text())


def _load(out: Path) -> optuna.Study:
    return optuna.load_study(study_name="tune-ppo-tiny", storage=f"sqlite:///{out / 'study.db'}")


def test_search_writes_a_sqlite_study_and_trial_runs(study, files, capsys):
    out = files["out"]
    assert (out / "study.db").is_file()
    trials = _load(out).trials
    assert [t.state for t in trials] == [optuna.trial.TrialState.COMPLETE] * 2
    assert study["trials_by_state"]["complete"] == 2 and study["trials_total"] == 2
    for t in trials:
        assert set(t.params) == set(SPACE["ppo"])
        finals = []
        for seed in (0, 1):
            run = out / f"trial_{t.number}" / f"seed_{seed}"
            finals.append(json.loads((run / "summary.json").read_text())["final_eval_mean_return"])
            assert json.loads((run / "run.json").read_text())["seed"] == seed
        # the value is the mean over seeds of each run's own final evaluation
        assert t.value == pytest.approx(np.mean(finals), abs=1e-12)
        # every intermediate evaluation was reported, seed 1's after seed 0's 1024 steps
        assert sorted(t.intermediate_values) == [256, 512, 768, 1024, 1280, 1536, 1792, 2048]
        trained = read_config(out / f"trial_{t.number}" / "seed_0" / "config.yml")
        assert trained["gamma"] == t.params["gamma"]
        w = t.params["net_width"]
        assert trained["policy_kwargs"] == (
            f"dict(net_arch=dict(pi=[{w}, {w}], vf=[{w}, {w}]), log_std_init=-0.5)"
        )
        assert trained["learning_rate"] == f"lin_{t.params['learning_rate']!r}"
    best = max(trials, key=lambda t: t.value)
    assert (study["best_trial"], study["best_value"]) == (best.number, best.value)
    assert study["best_params"] == best.params


def test_same_command_again_resumes_the_study(study, files, capsys):
    out = files["out"]
    before = [(t.number, t.params, t.value) for t in _load(out).trials]
    kwargs = dict(
        config=files["config"], space=files["space"], out=out, seeds=2, sampler="random",
        sampler_seed=0, **RUN,
    )  # fmt: skip
    summary = tune("ppo", trials=2, **kwargs)
    assert summary["trials_total"] == 2  # the study already has its two trials: nothing to do
    lines = []
    summary = tune("ppo", trials=3, log=lines.append, **kwargs)
    assert summary["trials_total"] == 3 and summary["trials_by_state"]["complete"] == 3
    after = _load(out).trials
    assert [(t.number, t.params, t.value) for t in after[:2]] == before
    # the same sampler seed again draws a new point, not the first trial's
    assert after[2].params != after[0].params
    assert len(lines) == 1 and lines[0].startswith("trial 2: return ")
    assert (out / "trial_2" / "seed_1" / "summary.json").is_file()
    with pytest.raises(ValueError, match="other settings.*metric"):
        tune("ppo", trials=4, metric="success", **kwargs)


def test_best_config_loads_and_trains(study, files, tmp_path):
    best_yml = Path(study["best_config"])
    assert best_yml == files["out"] / "best.yml"
    env_id, hp = read_env_config(best_yml)
    trial = _load(files["out"]).best_trial
    assert env_id == ENV_ID
    assert hp == {**trial.user_attrs["config"], "n_timesteps": TINY["n_timesteps"]}
    assert hp["env_kwargs"] == TINY["env_kwargs"] and hp["n_epochs"] == TINY["n_epochs"]
    summary = train(
        "ppo", config=best_yml, timesteps=256, out=tmp_path / "run", eval_episodes=2,
        progress=False, command="t",
    )  # fmt: skip
    assert summary["timesteps"] >= 256 and np.isfinite(summary["final_eval_mean_return"])


def _one_trial(pruner: optuna.pruners.BasePruner, config: Path, out: Path, offset: int):
    study = optuna.create_study(direction="maximize", pruner=pruner)

    def objective(trial: optuna.Trial) -> float:
        train(
            "ppo", config=config, timesteps=512, out=out, eval_episodes=2, eval_every=128,
            progress=False, command="t", callbacks=[trial_report_callback(trial, "return", offset)],
        )  # fmt: skip
        return 0.0

    study.optimize(objective, n_trials=1)
    return study.trials[0]


def test_intermediate_evaluations_are_reported_and_prune(files, tmp_path):
    kept = _one_trial(optuna.pruners.NopPruner(), files["config"], tmp_path / "kept", 10_000)
    assert kept.state == optuna.trial.TrialState.COMPLETE
    assert sorted(kept.intermediate_values) == [10_128, 10_256, 10_384, 10_512]
    evaluations = np.load(tmp_path / "kept" / "eval" / "evaluations.npz")
    assert [kept.intermediate_values[10_000 + int(s)] for s in evaluations["timesteps"]] == (
        pytest.approx(evaluations["results"].mean(axis=1).tolist(), rel=1e-6)
    )
    cut = _one_trial(
        optuna.pruners.ThresholdPruner(lower=1e9), files["config"], tmp_path / "cut", 0
    )
    assert cut.state == optuna.trial.TrialState.PRUNED
    assert list(cut.intermediate_values) == [128]
    assert not (tmp_path / "cut" / "summary.json").exists()  # stopped at the first evaluation


def test_trial_hyperparams_keep_the_base_config():
    base = read_config(default_config_path("ppo", False))
    spec = TrainSpec.from_hyperparams("ppo", base)
    params = {"net_width": 128, "learning_rate": 1e-4, "batch_size": 4096, "n_steps": 64}
    hp = trial_hyperparams("ppo", base, params, spec.algo_kwargs["policy_kwargs"])
    assert hp["learning_rate"] == "lin_0.0001"  # the base's schedule, from the sampled value
    assert hp["batch_size"] == 64 * base["n_envs"]  # capped at the rollout
    assert hp["target_kl"] == base["target_kl"] and hp["env_kwargs"] == base["env_kwargs"]
    kwargs = TrainSpec.from_hyperparams("ppo", hp).algo_kwargs["policy_kwargs"]
    assert kwargs == {"net_arch": {"pi": [128, 128], "vf": [128, 128]}, "log_std_init": -0.5}
    base = read_config(default_config_path("sac", False))
    spec = TrainSpec.from_hyperparams("sac", base)
    hp = trial_hyperparams(
        "sac", base, {"train_freq": 8, "net_width": 64}, spec.algo_kwargs["policy_kwargs"]
    )
    assert (hp["train_freq"], hp["gradient_steps"]) == (8, 8)
    assert TrainSpec.from_hyperparams("sac", hp).algo_kwargs["policy_kwargs"] == {
        "net_arch": [64, 64]
    }


@pytest.mark.parametrize("algo", sorted(ALGOS))
def test_shipped_spaces_give_valid_configs(algo):
    space = read_space(default_space_path(algo), algo)
    base = read_config(default_config_path(algo, False))
    spec = TrainSpec.from_hyperparams(algo, base)
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
    for _ in range(5):
        params = sample_params(study.ask(), space)
        hp = trial_hyperparams(algo, base, params, spec.algo_kwargs["policy_kwargs"])
        TrainSpec.from_hyperparams(algo, hp)
        assert set(base) <= set(hp)


def test_bad_arguments_give_clear_errors(files, tmp_path):
    kwargs = dict(config=files["config"], space=files["space"], out=tmp_path / "s", **RUN)
    with pytest.raises(ValueError, match="trials: must be an integer >= 1, got 0"):
        tune("ppo", trials=0, **kwargs)
    with pytest.raises(ValueError, match="algo: expected one of ppo, sac, td3, got 'a2c'"):
        tune("a2c", trials=1, **kwargs)
    with pytest.raises(ValueError, match="seeds"):
        tune("ppo", trials=1, seeds=0, **kwargs)
    with pytest.raises(ValueError, match="--storage not-a-url: cannot open"):
        tune("ppo", trials=1, storage="not-a-url", **kwargs)
    with pytest.raises(
        ValueError, match="--storage sqlite:////nonexistent/dir/study.db: cannot open"
    ):
        tune("ppo", trials=1, storage="sqlite:////nonexistent/dir/study.db", **kwargs)
    with pytest.raises(ValueError, match=r"postgresql://me:\*\*\*@127.0.0.1:1/db: cannot open"):
        tune("ppo", trials=1, storage="postgresql://me:secret@127.0.0.1:1/db", **kwargs)
    bad = _write(tmp_path / "bad.yml", {"ppo": {"gamma": {"float": [0.9]}}})
    with pytest.raises(ValueError, match="gamma: float must be"):
        tune("ppo", trials=1, **{**kwargs, "space": bad})
    bad = _write(tmp_path / "bad.yml", {"ppo": {"gama": {"choices": [0.9]}}})
    with pytest.raises(ValueError, match="gama: not a hyperparameter of ppo"):
        tune("ppo", trials=1, **{**kwargs, "space": bad})
    with pytest.raises(ValueError, match="expected one top-level key 'sac'"):
        tune("sac", trials=1, **kwargs)
    # a new study may not write over another study's trial directories
    (tmp_path / "s" / "trial_0").mkdir(parents=True)
    with pytest.raises(ValueError, match="holds trial directories"):
        tune("ppo", trials=1, **kwargs)


def test_search_workers_on_ray_share_one_study(ray_local, files, tmp_path):
    out = tmp_path / "ray"
    argv = ["tune", "--algo", "ppo", "--config", str(files["config"]), "--space",
            str(files["space"]), "--trials", "3", "--timesteps", "1024", "--eval-every", "512",
            "--eval-episodes", "2", "--out", str(out), "--sampler", "random", "--pruner",
            "none", "--ray", "--workers", "2", "--json", str(tmp_path / "s.json")]  # fmt: skip
    assert main(argv) == 0
    summary = json.loads((tmp_path / "s.json").read_text())
    assert summary["workers"] == 2
    trials = _load(out).trials
    done = [t for t in trials if t.state == optuna.trial.TrialState.COMPLETE]
    # 3 finished trials, and at most one more that the other worker had begun.
    assert summary["trials_by_state"]["complete"] == len(done) and 3 <= len(done) <= 4
    assert sorted(int(p.name.split("_")[1]) for p in out.glob("trial_*")) == [
        t.number for t in trials
    ]
    # The trials ran in the Ray workers (at most two processes), not in this one.
    workers = {t.user_attrs["worker"] for t in trials}
    assert 1 <= len(workers) <= 2 and f"{socket.gethostname()}:{os.getpid()}" not in workers
    assert summary["best_value"] == max(t.value for t in done)
    with pytest.raises(ValueError, match="an SQLite file is one machine's"):
        tune_on_ray("ppo", "auto", 2, config=files["config"], trials=1)

"""cmg-gym train: short runs of each algorithm, resume after SIGKILL, the agent loader."""

from __future__ import annotations

import copy
import functools
import json
import os
import pickle
import re
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
import yaml
from gymnasium import spaces
from stable_baselines3 import PPO, SAC
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.save_util import load_from_pkl

import training.learning.train
from cmg_gym.cli import main
from cmg_gym.config import SlewConfig
from training.agents.format import ALGOS
from training.agents.loading import UnsafeAgentWarning, load_policy
from training.learning.train import (
    ENV_ID,
    TrainSpec,
    latest_checkpoint,
    read_config,
    read_env_config,
    train,
)

# 20 s episodes (40 steps) keep the end-of-run evaluations short.
ENV_KWARGS = {"scenario": "paper_yaw_offset", "horizon": 20.0}
SMALL = {
    "ppo": {"n_steps": 64, "batch_size": 128, "n_epochs": 2},
    "sac": {"learning_starts": 200, "batch_size": 64, "buffer_size": 5000},
    "td3": {
        "learning_starts": 200,
        "batch_size": 64,
        "buffer_size": 5000,
        "noise_type": "normal",
        "noise_std": 0.1,
    },
}


def _config(tmp_path: Path, algo: str, **extra) -> Path:
    hp = {
        "n_timesteps": 1000,
        "policy": "MlpPolicy",
        "n_envs": 4,
        "normalize": "dict(norm_obs=True, norm_reward=False)",
        "policy_kwargs": "dict(net_arch=[16, 16])",
        "env_kwargs": ENV_KWARGS,
        **SMALL[algo],
        **extra,
    }
    path = tmp_path / f"{algo}.yml"
    path.write_text(yaml.safe_dump({ENV_ID: hp}))
    return path


@pytest.fixture(scope="module")
def ppo_run(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("ppo")
    out = tmp / "run"
    train("ppo", config=_config(tmp, "ppo"), out=out, eval_episodes=2, progress=False, command="t")
    return out


def test_ppo_run_directory_is_complete(ppo_run):
    summary = json.loads((ppo_run / "summary.json").read_text())
    # PPO collects whole rollouts: 4 envs x 64 steps = 256 per update, so 1024 steps.
    assert summary["timesteps"] == 1024 and summary["algo"] == "ppo"
    assert summary["wall_time_s"] > 0 and summary["seed"] == 0
    for key in ("final_eval_success_rate", "final_eval_mean_return", "paper_final_error_deg"):
        assert np.isfinite(summary[key])
    # A return is a sum of 40 per-step rewards, each in [-1.6, 0] with these weights.
    assert -40 * 1.61 <= summary["final_eval_mean_return"] <= 0
    safe = ("agent.json", "policy.safetensors", "normalization.json")
    for name in ("model.zip", "vecnormalize.pkl", "config.yml", "run.json", *safe):
        assert (ppo_run / name).is_file(), name
    for name in ("best_model.zip", "vecnormalize.pkl", *safe):
        assert (ppo_run / "best" / name).is_file(), name
    assert list((ppo_run / "tb").rglob("events.out.tfevents*"))
    assert read_env_config(ppo_run / "config.yml") == (ENV_ID, read_config(ppo_run / "config.yml"))
    assert read_config(ppo_run / "config.yml")["env_kwargs"] == ENV_KWARGS
    run = json.loads((ppo_run / "run.json").read_text())
    assert run["env_id"] == summary["env_id"] == ENV_ID
    agent = json.loads((ppo_run / "agent.json").read_text())
    assert agent["env_id"] == ENV_ID and agent["env_kwargs"] == ENV_KWARGS
    assert agent["num_timesteps"] == 1024 and agent["algo"] == "ppo"


def test_summary_numbers_are_those_of_evaluate(ppo_run):
    """summary.json's evaluation set is evaluate()'s (episode i seeded EVAL_SEED + i in the
    training env) and its paper check is evaluate() on the paper's slew, seed 0."""
    from baselines.evaluation import MIN_MEASURE_TARGET, evaluate
    from training.learning.train import EVAL_SEED

    summary = json.loads((ppo_run / "summary.json").read_text())
    horizon = {"horizon": ENV_KWARGS["horizon"]}
    policy = load_policy(ppo_run, SlewConfig(**ENV_KWARGS))
    ev = evaluate(policy, "paper_yaw_offset", 2, EVAL_SEED, env_kwargs=horizon, progress=False)
    assert summary["final_eval_seed"] == EVAL_SEED and summary["final_eval_episodes"] == 2
    assert summary["final_eval_success_rate"] == ev.aggregate["success_rate"]
    assert summary["final_eval_mean_return"] == ev.aggregate["episode_return_mean"]
    assert summary["final_eval_std_return"] == ev.aggregate["episode_return_std"]
    paper_policy = load_policy(ppo_run, SlewConfig(scenario="paper", horizon=20.0))
    paper = evaluate(paper_policy, "paper", 1, 0, env_kwargs=horizon, progress=False).episodes[0]
    assert summary["paper_final_error_deg"] == paper["final_error_deg"]
    assert summary["paper_min_singularity_measure"] == paper["min_singularity_measure"]
    assert summary["paper_target_met"] == (
        paper["success"] and paper["min_singularity_measure"] > MIN_MEASURE_TARGET
    )


def test_ship_copies_the_safe_agent_with_a_manifest(ppo_run, tmp_path):
    from training.agents.format import verify_manifest
    from training.ship import ship

    root = tmp_path / "pretrained"
    summary = ship(ppo_run, "mine", model="best", root=root)
    dest = root / "mine"
    assert sorted(p.name for p in dest.iterdir()) == [
        "COMMAND", "agent.json", "config.yml", "normalization.json", "policy.safetensors",
        "run.json", "summary.json",
    ]  # fmt: skip
    assert verify_manifest(dest) and summary["env_id"] == ENV_ID and summary["model"] == "best"
    assert json.loads((dest / "summary.json").read_text()) == json.loads(json.dumps(summary))
    assert load_policy(dest, SlewConfig(**ENV_KWARGS)).predict(np.zeros(18))[0].shape == (4,)


def test_extra_callbacks_run(tmp_path):
    class Count(BaseCallback):
        calls = 0

        def _on_step(self) -> bool:
            Count.calls += 1
            return True

    train(
        "ppo", config=_config(tmp_path, "ppo", n_timesteps=256), out=tmp_path / "run",
        eval_episodes=1, progress=False, command="t", callbacks=[Count()],
    )  # fmt: skip
    assert Count.calls == 256 // 4


@pytest.mark.parametrize("algo", ["sac", "td3"])
def test_off_policy_runs_produce_loadable_models(tmp_path, algo):
    out = tmp_path / "run"
    summary = train(
        algo, config=_config(tmp_path, algo), out=out, eval_episodes=2, progress=False, command="t"
    )
    assert summary["timesteps"] == 1000
    policy = load_policy(str(out), SlewConfig(**ENV_KWARGS))
    action, _ = policy.predict(np.zeros((3, 18), dtype=np.float32))
    assert action.shape == (3, 4) and np.all(np.abs(action) <= 1)
    ckpt = latest_checkpoint(out)
    assert ckpt is not None
    # The newest checkpoint's replay buffer (only that one is kept), holding every
    # transition of the run: what --resume goes on from.
    steps = ckpt[0]
    buffers = [p.name for p in (out / "checkpoints").glob("model_replay_buffer_*")]
    assert buffers == [f"model_replay_buffer_{steps}_steps.pkl"]
    rb = load_from_pkl(str(out / "checkpoints" / buffers[0]))
    assert steps == 1000 and rb.pos * rb.n_envs == steps and not rb.full


def test_loaded_policy_applies_saved_normalization(ppo_run):
    """The loader's action equals the raw model's on observations normalized by hand with the
    saved running mean and variance (VecNormalize: clip((x - mu) / sqrt(var + eps)))."""
    import pickle

    model = PPO.load(ppo_run / "model.zip", device="cpu")
    with (ppo_run / "vecnormalize.pkl").open("rb") as fh:
        vn = pickle.load(fh)
    rng = np.random.default_rng(0)
    obs = rng.uniform(-1, 1, size=(5, 18)).astype(np.float32)
    norm = np.clip(
        (obs - vn.obs_rms.mean) / np.sqrt(vn.obs_rms.var + vn.epsilon), -vn.clip_obs, vn.clip_obs
    ).astype(np.float32)
    expected, _ = model.predict(norm, deterministic=True)
    got, _ = load_policy(str(ppo_run), SlewConfig(**ENV_KWARGS)).predict(obs)
    np.testing.assert_allclose(got, np.clip(expected, -1, 1), atol=1e-6)


def test_evaluate_twice_gives_same_numbers(ppo_run):
    from baselines.evaluation import evaluate

    policy = load_policy(str(ppo_run), SlewConfig(**ENV_KWARGS))
    kwargs = {"horizon": ENV_KWARGS["horizon"]}
    a = evaluate(policy, "paper_yaw_offset", 3, seed=4, env_kwargs=kwargs, progress=False)
    b = evaluate(policy, "paper_yaw_offset", 3, seed=4, env_kwargs=kwargs, progress=False)
    assert a.episodes == b.episodes and len(a.episodes) == 3


def test_bad_model_files_give_clear_errors(ppo_run, tmp_path):
    """SB3's own files (loaded with trust only); tests/test_agent_security.py has the rest."""
    cfg = SlewConfig(**ENV_KWARGS)
    trusted = functools.partial(load_policy, trust=True, env_id="CMGSlew-v0")
    with pytest.raises(FileNotFoundError, match="nothing.zip"):
        trusted(str(tmp_path / "nothing.zip"), cfg)
    not_zip = tmp_path / "garbage.zip"
    not_zip.write_bytes(b"this is not a model")
    with pytest.raises(ValueError, match="garbage.zip.*not a zip"):
        trusted(str(not_zip), cfg)
    truncated = tmp_path / "truncated.zip"
    data = (ppo_run / "model.zip").read_bytes()
    truncated.write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match="truncated.zip"):
        trusted(str(truncated), cfg)
    # A zip that is not an SB3 model.
    other = tmp_path / "other.zip"
    with zipfile.ZipFile(other, "w") as zf:
        zf.writestr("hello.txt", "hi")
    with pytest.raises(ValueError, match="other.zip"):
        trusted(str(other), cfg)
    # Wrong algo: a run.json that claims SAC beside a PPO model.
    wrong = tmp_path / "wrong_algo"
    wrong.mkdir()
    (wrong / "model.zip").write_bytes(data)
    (wrong / "run.json").write_text(json.dumps({"algo": "sac"}))
    with pytest.raises(ValueError, match="SAC"), pytest.warns(UnsafeAgentWarning):
        trusted(str(wrong), cfg)
    # Wrong spaces: a model of another env.
    pend = tmp_path / "pendulum.zip"
    SAC("MlpPolicy", "Pendulum-v1", device="cpu", buffer_size=10).save(pend)
    with pytest.raises(ValueError, match=r"pendulum.zip.*\(3,\)"), pytest.warns(UnsafeAgentWarning):
        trusted(str(pend), cfg)
    # Wrong horizon: the time entries of the observation would mean other things.
    with pytest.raises(ValueError, match="horizon"):
        load_policy(str(ppo_run), SlewConfig(horizon=200.0))


def test_config_errors_name_the_problem(tmp_path):
    with pytest.raises(ValueError, match="env_wrapper"):
        TrainSpec.from_hyperparams("ppo", {"env_wrapper": "gymnasium.wrappers.ClipAction"})
    with pytest.raises(ValueError, match="dt"):
        TrainSpec.from_hyperparams("ppo", {"env_kwargs": {"dt": -1.0}})
    with pytest.raises(ValueError, match="algo"):
        TrainSpec.from_hyperparams("a2c", {})
    # policy_kwargs strings are read, never run: a sandbox escape is refused
    escape = "dict(x=().__class__.__base__.__subclasses__())"
    with pytest.raises(ValueError, match="policy_kwargs: cannot read.*not allowed"):
        TrainSpec.from_hyperparams("ppo", {"policy_kwargs": escape})
    spec = TrainSpec.from_hyperparams("ppo", {"policy_kwargs": "dict(activation_fn=nn.ReLU)"})
    assert spec.algo_kwargs["policy_kwargs"] == {"activation_fn": torch.nn.ReLU}
    bad = tmp_path / "bad.yml"
    bad.write_text(yaml.safe_dump({"Pendulum-v1": {}}))
    with pytest.raises(ValueError, match="'Pendulum-v1' is not a cmg-gym env id.*CMGSlew-v0"):
        read_config(bad)
    bad.write_text(yaml.safe_dump({ENV_ID: {}, "CMGSlew-v1": {}}))
    with pytest.raises(ValueError, match="one top-level key"):
        read_config(bad)
    bad.write_text(yaml.safe_dump([1, 2]))
    with pytest.raises(ValueError, match="one top-level key"):
        read_config(bad)
    good = tmp_path / "good.yml"
    good.write_text(yaml.safe_dump({ENV_ID: {"n_envs": 2}}))
    assert read_env_config(good) == (ENV_ID, {"n_envs": 2})
    spec = TrainSpec.from_hyperparams("td3", {"noise_type": "normal", "noise_std": 0.2})
    noise = spec.algo_arguments(spaces.Box(-1, 1, (3,)))["action_noise"]
    np.testing.assert_array_equal(noise._sigma, [0.2, 0.2, 0.2])  # sized by the env


def _state_dicts(model) -> dict:
    """Everything SB3 saves of a model's torch state: the policy's weights, every optimizer
    (and SAC's entropy coefficient), by SB3's own list of them."""
    from stable_baselines3.common.save_util import recursive_getattr

    names, variables = model._get_torch_save_params()
    out = {n: copy.deepcopy(recursive_getattr(model, n).state_dict()) for n in names}
    out.update({v: recursive_getattr(model, v).detach().clone() for v in variables or []})
    return out


BUFFER_FIELDS = ("observations", "next_observations", "actions", "rewards", "dones", "timeouts")


class RestoredState(BaseCallback):
    """What training goes on from, as it starts: weights, optimizers, statistics, buffer."""

    def _on_training_start(self) -> None:
        self.start_timesteps = self.model.num_timesteps
        self.torch_state = _state_dicts(self.model)
        vn = self.model.get_vec_normalize_env()
        self.statistics = {
            name: (rms.mean.copy(), rms.var.copy(), rms.count)
            for name, rms in (("obs_rms", vn.obs_rms), ("ret_rms", vn.ret_rms))
        }
        rb = getattr(self.model, "replay_buffer", None)
        self.buffer = None
        if rb is not None:
            self.buffer = {f: getattr(rb, f).copy() for f in BUFFER_FIELDS if hasattr(rb, f)}
            self.buffer.update(pos=rb.pos, full=rb.full)

    def _on_step(self) -> bool:
        return True


def _assert_identical(got, expected, where="") -> None:
    if isinstance(expected, dict):
        assert set(got) == set(expected), where
        for k in expected:
            _assert_identical(got[k], expected[k], f"{where}.{k}")
    elif isinstance(expected, (list, tuple)):
        assert len(got) == len(expected), where
        for i, (a, b) in enumerate(zip(got, expected, strict=True)):
            _assert_identical(a, b, f"{where}[{i}]")
    elif isinstance(expected, torch.Tensor):
        assert torch.equal(got, expected), where
    elif isinstance(expected, np.ndarray):
        np.testing.assert_array_equal(got, expected, err_msg=where)
    else:
        assert got == expected, where


@pytest.mark.parametrize("algo", ["ppo", "sac"])
def test_resume_after_sigkill_restores_the_checkpoint(tmp_path, monkeypatch, capsys, algo):
    """Kill a run (SIGKILL) after its second checkpoint; ``cmg-gym train --resume`` goes on
    from the newest checkpoint with exactly its policy weights, optimizer states,
    normalization statistics and (SAC) replay buffer, keeps every checkpoint written
    before the kill (but older replay buffers) and reaches the target."""
    cfg = _config(tmp_path, algo)
    out = tmp_path / "run"
    # The console script (not python -m from the checkout, where a stale egg-info could shadow
    # the installed entry points).
    exe = str(Path(sys.executable).with_name("cmg-gym"))
    cmd = [exe, "train", "--algo", algo, "--config", str(cfg)]
    cmd += ["--out", str(out), "--checkpoint-every", "256", "--eval-every", "100000"]
    cmd += ["--timesteps", "10000000", "--no-progress", "--eval-episodes", "2"]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 90
    try:
        while (
            time.monotonic() < deadline and len(list(out.glob("checkpoints/model_*_steps.zip"))) < 2
        ):
            assert proc.poll() is None, proc.stderr.read().decode()
            time.sleep(0.05)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    before = {p.name: p.read_bytes() for p in (out / "checkpoints").iterdir()}
    steps, ckpt_zip = latest_checkpoint(out)
    assert steps >= 512
    target = steps + 256

    # The checkpoint resumed from, read here with SB3 itself (these are our own files).
    expected = ALGOS[algo].load(ckpt_zip, device="cpu")
    with (out / "checkpoints" / f"model_vecnormalize_{steps}_steps.pkl").open("rb") as fh:
        expected_vn = pickle.load(fh)
    rb_path = out / "checkpoints" / f"model_replay_buffer_{steps}_steps.pkl"
    rb = load_from_pkl(str(rb_path)) if algo == "sac" else None

    probe = RestoredState()
    monkeypatch.setattr(
        training.learning.train,
        "train",
        functools.partial(training.learning.train.train, callbacks=[probe]),
    )
    argv = ["train", "--algo", algo, "--out", str(out), "--resume"]
    argv += ["--timesteps", str(target), "--no-progress"]
    monkeypatch.setattr(sys, "argv", ["cmg-gym", *argv])  # the command line run.json records
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert f"resuming {out} from {ckpt_zip.name}" in printed
    assert f"resume: loading {ckpt_zip.name}" in printed and "trusted as your own" in printed

    assert probe.start_timesteps == steps
    _assert_identical(probe.torch_state, _state_dicts(expected), "torch state")
    for name in ("obs_rms", "ret_rms"):
        rms = getattr(expected_vn, name)
        _assert_identical(probe.statistics[name], (rms.mean, rms.var, rms.count), name)
    if rb is not None:
        want = {f: getattr(rb, f) for f in BUFFER_FIELDS if hasattr(rb, f)}
        _assert_identical(probe.buffer, {**want, "pos": rb.pos, "full": rb.full}, "buffer")
        assert rb.pos > 0 or rb.full
    else:
        assert probe.buffer is None

    summary = json.loads((out / "summary.json").read_text())
    assert summary["timesteps"] == target
    assert len(summary["commands"]) == 2 and "--resume" in summary["commands"][1]
    # Nothing saved before the kill is lost or changed. A checkpoint is complete when its
    # zip is written (last, after its statistics): the files of one the kill cut short
    # (newer than the one resumed from) are the resumed run's to write again.
    for name, content in before.items():
        if name.startswith((".", "model_replay_buffer_")):
            continue
        saved_at = int(re.search(r"_(\d+)_steps\.", name).group(1))
        if saved_at <= steps:
            assert (out / "checkpoints" / name).read_bytes() == content, name
    assert ALGOS[algo].load(out / "model.zip", device="cpu").num_timesteps == target
    assert len(list(out.glob("checkpoints/model_replay_buffer_*"))) == (algo == "sac")


def test_init_from_starts_with_the_agents_weights_and_statistics(ppo_run, tmp_path):
    # learning rate 0: whatever the run does, its weights stay what it started from
    out = tmp_path / "ft"
    config = _config(tmp_path, "ppo", n_timesteps=256, learning_rate=0.0)
    train("ppo", config=config, out=out, init_from=ppo_run, eval_episodes=2, progress=False,
          command="t")  # fmt: skip
    from safetensors.numpy import load_file

    ours, theirs = load_file(out / "policy.safetensors"), load_file(ppo_run / "policy.safetensors")
    assert sorted(ours) == sorted(theirs)
    for key in theirs:
        np.testing.assert_array_equal(ours[key], theirs[key])
    norm = json.loads((out / "normalization.json").read_text())
    source = json.loads((ppo_run / "normalization.json").read_text())
    # the statistics go on from the agent's (its count plus this run's samples)
    assert norm["count"] > source["count"]
    assert np.allclose(norm["mean"], source["mean"], atol=0.5)
    record = json.loads((out / "run.json").read_text())["init_from"]
    assert record["path"] == str(ppo_run) and record["num_timesteps"] > 0
    assert len(record["policy_sha256"]) == 64
    # with the default learning rate the weights move
    out2 = tmp_path / "ft2"
    train("ppo", config=_config(tmp_path, "ppo", n_timesteps=256), out=out2, init_from=ppo_run,
          eval_episodes=2, progress=False, command="t")  # fmt: skip
    moved = load_file(out2 / "policy.safetensors")
    assert any(not np.array_equal(moved[k], theirs[k]) for k in theirs)


def test_init_from_mismatches_are_refused_before_any_run_directory(ppo_run, tmp_path):
    cases = [
        ("sac", {}, "is a ppo agent"),
        ("ppo", {"policy_kwargs": "dict(net_arch=[8])"}, "network does not match"),
        ("ppo", {"normalize": "dict(norm_obs=False)"}, "observation normalization"),
    ]
    for i, (algo, extra, message) in enumerate(cases):
        (tmp_path / f"c{i}").mkdir()
        kwargs = dict(algo=algo, config=_config(tmp_path / f"c{i}", algo, **extra))
        out = tmp_path / f"bad{i}"
        with pytest.raises(ValueError, match=message):
            train(out=out, init_from=ppo_run, progress=False, command="t", **kwargs)
        assert not out.exists()
    with pytest.raises(ValueError, match="has no agent.json"):
        train("ppo", config=_config(tmp_path, "ppo"), out=tmp_path / "x", init_from=tmp_path,
              progress=False, command="t")  # fmt: skip
    with pytest.raises(ValueError, match="not with --resume"):
        train("ppo", out=ppo_run, resume=True, init_from=ppo_run, progress=False, command="t")
    assert not (tmp_path / "x").exists()


# -- residual agents at the task's scale ------------------------------------------------------


@pytest.mark.parametrize("algo", ["ppo", "sac", "td3"])
def test_a_new_residual_agent_corrects_by_exactly_zero(algo, tmp_path):
    # The output layer is zeroed (training.learning.train.zero_correction): the agent
    # starts as its base policy instead of adding a random constant rate bias.
    cfg = _config(tmp_path, algo, n_timesteps=200 if algo == "ppo" else 1)
    spec = TrainSpec.from_hyperparams(algo, read_env_config(cfg)[1], residual="pinv")
    cls = ALGOS[algo]
    env = gym.make(ENV_ID, **ENV_KWARGS)
    model = cls("MlpPolicy", env, seed=3, **spec.algo_arguments(env.action_space))
    obs = np.random.default_rng(0).normal(size=(64, *env.observation_space.shape))
    before, _ = model.predict(obs, deterministic=True)
    assert np.abs(before).max() > 1e-6  # a random output layer acts: the check can fail
    training.learning.train.zero_correction(model)
    after, _ = model.predict(obs, deterministic=True)
    # TD3/SAC squash with tanh, PPO's mean is the layer itself: 0 either way
    np.testing.assert_array_equal(after, np.zeros_like(after))
    if algo == "td3":
        for a, b in zip(model.actor.parameters(), model.actor_target.parameters(), strict=True):
            assert torch.equal(a, b)
    env.close()


def test_critic_warmup_freezes_the_actor_of_a_residual_ppo_run(tmp_path):
    with pytest.raises(ValueError, match="critic_warmup: expected a whole number"):
        TrainSpec.from_hyperparams("ppo", {"critic_warmup": -1})
    with pytest.raises(ValueError, match="critic_warmup: implemented for ppo, not sac"):
        TrainSpec.from_hyperparams("sac", {"critic_warmup": 2})
    # 4 envs x 64 steps a rollout, 2 rollouts of warm-up, 3 rollouts: the updates after the
    # first two move the critic alone, the third the actor too
    cfg = _config(tmp_path, "ppo", n_timesteps=768, batch_size=256, critic_warmup=2)
    seen: list[tuple[int, bool, bool]] = []

    class Watch(BaseCallback):
        def _on_rollout_end(self) -> None:  # after the run's ActorFreeze, before the update
            params = dict(self.model.policy.named_parameters())
            seen.append((
                self.model.num_timesteps,
                bool(params["action_net.weight"].requires_grad),
                bool(params["value_net.weight"].requires_grad),
            ))  # fmt: skip

        def _on_step(self) -> bool:
            return True

    out = tmp_path / "run"
    train("ppo", config=cfg, out=out, residual="pinv", eval_episodes=1, progress=False,
          command="t", callbacks=[Watch()])  # fmt: skip
    assert seen == [(256, False, True), (512, False, True), (768, True, True)], seen


SHIPPED_CONFIGS = sorted(
    p
    for p in (Path(__file__).parent.parent / "training" / "configs").glob("*.yml")
    if not p.name.startswith("tune_")  # search spaces, tested in test_tune
)


@pytest.mark.parametrize("path", SHIPPED_CONFIGS, ids=lambda p: p.name)
def test_every_shipped_config_builds_its_training_spec(path):
    # A key the trainer does not know, or a value it refuses, fails here rather than
    # minutes into somebody's run.
    algo = path.name.split("_")[0].removesuffix(".yml")
    env_id, hp = read_env_config(path)
    spec = TrainSpec.from_hyperparams(algo, hp, env_id=env_id)
    assert spec.env_id == env_id
    # RL steps, or none after learning from an expert (the students)
    assert spec.n_timesteps > 0 or (spec.n_timesteps == 0 and spec.imitation is not None)
    if "residual" in path.name:
        assert spec.residual is not None and 0 < spec.residual_scale <= 1

"""Checks of an installed cmg-gym, run by the interpreter of a fresh virtual environment
that holds the wheel and its core dependencies only (``tests/test_installed.py``).

Run from a directory outside the repository, so nothing resolves against the source
tree: every env id (single and batched), the reference on the paper's slew to its
documented error, the learned planner's shipped model on a random slew, a shipped agent
evaluated by name, ``cmg-gym evaluate`` and ``cmg-gym agents``, all without torch. Prints one ``ok <what>`` line per check and
exits non-zero at the first failure, with the failure's message.
"""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import gymnasium as gym

PAPER_ERROR_DEG = 1e-3
"""The reference ends the paper's slew 1e-4 deg from the target at dt = 0.5 s (README):
an order of magnitude of slack for the platform, far below any broken plan's error."""


def ok(what: str) -> None:
    print(f"ok {what}", flush=True)


def check_outside_the_repo() -> None:
    import baselines
    import cmg_gym
    import training

    for module in (cmg_gym, baselines, training):
        where = Path(module.__file__).resolve()
        assert "site-packages" in where.parts, f"{module.__name__} imported from {where}"
    assert importlib.util.find_spec("torch") is None, "torch is installed"
    ok("imported from site-packages, torch absent")


def check_env_ids() -> None:
    import cmg_gym  # noqa: F401  (registers every env id: nothing else is imported first)

    ids = ("CMGSlew-v0", "CMGSlew-v1", "CMGSteering-v0")
    for env_id in ids:
        for name in (env_id, f"cmg_gym:{env_id}"):
            env = gym.make(name)
            obs, _ = env.reset(seed=0)
            obs, *_ = env.step(env.action_space.sample())
            assert env.observation_space.contains(obs), name
            env.close()
        envs = gym.make_vec(env_id, num_envs=3)
        assert type(envs).__module__.split(".")[0] in ("cmg_gym", "baselines"), type(envs)
        obs, _ = envs.reset(seed=0)
        assert obs.shape[0] == 3, obs.shape
        envs.close()
    ok(f"gym.make and gym.make_vec of {', '.join(ids)} (also as cmg_gym:ID)")


def check_reference_on_the_paper_slew() -> None:
    from baselines.evaluation import evaluate
    from baselines.policies import make_policy
    from cmg_gym.config import SlewConfig

    config = SlewConfig(scenario="paper")
    result = evaluate(make_policy("reference", config), "paper", 1, 0, progress=False)
    error = float(result.episodes[0]["final_error_deg"])
    assert error <= PAPER_ERROR_DEG, f"reference ends the paper slew {error:.3g} deg off"
    ok(f"reference on the paper slew: final error {error:.2g} deg")


def check_learned_plan() -> None:
    import warnings

    from baselines.evaluation import evaluate
    from baselines.learned_plan import LearnedPlanWarning
    from baselines.registry import build_policy
    from cmg_gym.config import SlewConfig

    config = SlewConfig(scenario="random")
    with warnings.catch_warnings():
        # A fallback to the optimizer would hide a broken model: make it an error here.
        warnings.simplefilter("error", LearnedPlanWarning)
        policy = build_policy("learned_plan", config)
        result = evaluate(policy, "random", 1, 0, progress=False)
    episode = result.episodes[0]
    assert episode["success"], f"learned_plan missed the random slew: {episode}"
    ok(f"learned_plan on a random slew: final error {float(episode['final_error_deg']):.2g} deg")


def check_shipped_agent_by_name() -> None:
    from baselines.evaluation import evaluate
    from training.agents import load_policy, shipped_names

    assert "ppo_v1_s2" in shipped_names(), shipped_names()
    policy = load_policy("ppo_v1_s2")
    result = evaluate(policy, "paper", 1, 0, progress=False, env_id="CMGSlew-v1")
    assert result.episodes, "no episode"
    error = float(result.episodes[0]["final_error_deg"])
    ok(f"load_policy('ppo_v1_s2') on the paper slew: final error {error:.3g} deg")
    try:
        load_policy("no_such_agent")
    except FileNotFoundError as exc:
        assert "ppo_v1_s2" in str(exc), exc
    else:
        raise AssertionError("an unknown agent name loaded")
    ok("an unknown name is refused with the shipped names")


def cli(*args: str) -> str:
    exe = Path(sys.executable).with_name("cmg-gym")
    done = subprocess.run([str(exe), *args], capture_output=True, text=True, check=False)
    assert done.returncode == 0, f"cmg-gym {' '.join(args)}: {done.stderr.strip()[-2000:]}"
    return done.stdout


def check_cli() -> None:
    assert cli("--version").strip() == "cmg-gym 0.2.0", cli("--version")
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "reference.json"
        cli("evaluate", "--policy", "reference", "--scenario", "paper", "--episodes", "1",
            "--json", str(out))  # fmt: skip
        assert json.loads(out.read_text()), "empty JSON"
        out = Path(tmp) / "agent.json"
        cli("evaluate", "--policy", "ppo_v1_s2", "--scenario", "paper", "--episodes", "1",
            "--json", str(out))  # fmt: skip
        assert json.loads(out.read_text()), "empty JSON"
    listing = cli("agents")
    for name in ("ppo_v1_s2", "ppo_steering_s1", "ppo_families_student_s1"):
        assert name in listing, listing
    ok("cmg-gym --version, evaluate (reference, ppo_v1_s2 by name), agents")


CHECKS = {
    "outside": check_outside_the_repo,
    "envs": check_env_ids,
    "reference": check_reference_on_the_paper_slew,
    "learned_plan": check_learned_plan,
    "agent": check_shipped_agent_by_name,
    "cli": check_cli,
}


def main(names: list[str]) -> int:
    for name in names or list(CHECKS):
        try:
            CHECKS[name]()
        except Exception as exc:  # noqa: BLE001  (report any failure as the check's)
            print(f"FAILED {name}: {type(exc).__name__}: {exc}", flush=True)
            return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

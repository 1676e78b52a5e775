"""Without torch (a ``pip install cmg-gym`` without the ``train`` extra), every shipped
agent loads and acts, ``cmg-gym evaluate`` evaluates one and ``cmg-gym export`` writes
its ONNX graph: in a subprocess where importing torch, SB3 or the Zoo fails."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np

from baselines.evaluation import evaluate
from training.agents.loading import load_policy, shipped_agents

ROOT = Path(__file__).resolve().parents[1]
BLOCKED = ("torch", "stable_baselines3", "sb3_contrib", "rl_zoo3")
PRELUDE = f"""
import sys


class Uninstalled:
    # A finder that says these packages are not installed, as pip would leave it.
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in {BLOCKED!r}:
            raise ModuleNotFoundError(f"No module named {{name!r}}", name=name)
        return None


sys.meta_path.insert(0, Uninstalled())
"""


def run_without_torch(code: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", PRELUDE + textwrap.dedent(code)],
        cwd=ROOT, capture_output=True, text=True, timeout=600,
    )  # fmt: skip


def test_the_blocking_works():
    proc = run_without_torch("import torch")
    assert proc.returncode != 0 and "ModuleNotFoundError" in proc.stderr


def test_every_shipped_agent_loads_and_acts_without_torch(tmp_path):
    out = tmp_path / "actions.json"
    proc = run_without_torch(f"""
        import json
        import gymnasium as gym
        import numpy as np
        import baselines  # registers CMGSteering-v0
        from training.agents.loading import load_policy, shipped_agents
        actions = {{}}
        for path in shipped_agents():
            policy = load_policy(path)
            env_id = policy.metadata.env_id
            kwargs = policy.metadata.env_kwargs
            env = gym.make(env_id, **kwargs)
            obs, _ = env.reset(seed=5)
            actions[path.name] = policy.predict(obs[None], episode_start=np.ones(1, bool))[0].tolist()
        assert not set(sys.modules) & set({BLOCKED!r})
        json.dump(actions, open({str(out)!r}, "w"))
    """)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    got = json.loads(out.read_text())
    assert set(got) == {p.name for p in shipped_agents()}
    import gymnasium as gym

    import baselines  # noqa: F401

    for path in shipped_agents():
        policy = load_policy(path)
        env = gym.make(policy.metadata.env_id, **policy.metadata.env_kwargs)
        obs, _ = env.reset(seed=5)
        expected, _ = policy.predict(obs[None], episode_start=np.ones(1, bool))
        np.testing.assert_array_equal(np.array(got[path.name], np.float32), expected)


def test_cli_evaluates_a_residual_agent_and_exports_onnx_without_torch(tmp_path):
    agent = Path(__file__).parent / "data" / "agents" / "sac_residual"
    result, onnx = tmp_path / "eval.json", tmp_path / "agent.onnx"
    proc = run_without_torch(f"""
        from cmg_gym.cli import main
        argv = ["evaluate", "--policy", {str(agent)!r}, "--episodes", "2", "--no-progress",
                "--json", {str(result)!r}]
        assert main(argv) == 0
        assert main(["export", {str(agent)!r}, "--onnx", {str(onnx)!r}]) == 0
        assert not set(sys.modules) & set({BLOCKED!r})
    """)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert "wrote" in proc.stdout and "residual_action" in proc.stdout
    data = json.loads(result.read_text())
    assert data["env_id"] == "CMGSlew-v0" and data["scenario"] == "paper_yaw_offset"
    direct = evaluate(load_policy(agent), "paper_yaw_offset", 2, 0, {}, False)
    assert data["episodes"] == json.loads(json.dumps(direct.episodes))
    import onnx as onnx_lib

    assert [o.name for o in onnx_lib.load(onnx).graph.output] == ["residual_action"]

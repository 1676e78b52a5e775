"""Compute per episode: the learned steering agent against the re-planning reference
(target: at least 100x less), measured in one run on the same 50 random slews.

The agent's compute is what replaces the planner: its network (``predict``, the compiled
path of ``training.agents.inference``) plus the steering law the env runs for it each step
(``SteeringLaw.command`` and ``rates``: the Eq. 18 torque, pseudoinverse, null vector,
Eq. 19 home term). The reference's is its ``predict``, which holds the plan, the
tracking law and the SLSQP re-planning. Physics is excluded on both sides. For
comparison the same agent's network is also timed as SB3's torch policy (one thread),
how it acted before the compiled path.

    python experiments/steering_compute.py [--agent DIR] [--episodes 50] [--seed 424242]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

import baselines  # noqa: F401  (registers CMGSteering-v0)
from baselines import steering_env
from baselines.evaluation import evaluate
from baselines.policies import make_policy
from cmg_gym.config import SlewConfigV1, make_config
from training.agents.format import read_agent
from training.agents.loading import load_policy

ROOT = Path(__file__).resolve().parents[1]


class Timed:
    """Sum of the wall time spent in a wrapped callable."""

    def __init__(self, fn: Any) -> None:
        self.fn, self.seconds = fn, 0.0

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        t0 = time.perf_counter()
        try:
            return self.fn(*args, **kwargs)
        finally:
            self.seconds += time.perf_counter() - t0


class TimedPolicy:
    def __init__(self, policy: Any, name: str) -> None:
        self.policy, self.name = policy, name
        self.predict = Timed(policy.predict)


class SB3Network:
    """The agent's network as SB3's torch policy, the normalization in numpy."""

    def __init__(self, agent_dir: str) -> None:
        _, self.policy, self.norm = read_agent(agent_dir)

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        obs = self.norm.apply(np.asarray(observation, dtype=np.float32)).astype(np.float32)
        return self.policy.predict(obs, state, episode_start, deterministic)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--agent", default=str(ROOT / "training/pretrained/ppo_steering_s1"))
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--seed", type=int, default=424242)
    args = p.parse_args(argv)
    torch.set_num_threads(1)

    law = steering_env.SteeringLaw
    command, rates = Timed(law.command), Timed(law.rates)
    law.command = lambda self, *a: command(self, *a)  # type: ignore[method-assign]
    law.rates = lambda self, *a: rates(self, *a)  # type: ignore[method-assign]
    agent = TimedPolicy(load_policy(args.agent), "agent")
    sb3 = TimedPolicy(SB3Network(args.agent), "agent (SB3)")
    ref = TimedPolicy(
        make_policy("reference_replan", make_config(SlewConfigV1, {"scenario": "random"})),
        "reference_replan",
    )

    def run(policy: TimedPolicy, env_id: str, batch: int) -> tuple[float, float]:
        """(predict s, steering law s) over the episodes, ``batch`` at a time."""
        for t in (policy.predict, command, rates):
            t.seconds = 0.0
        for start in range(0, args.episodes, batch):
            k = min(batch, args.episodes - start)
            res = evaluate(policy, "random", k, args.seed + start, progress=False, env_id=env_id)
            if res.aggregate["success_rate"] < 1.0:
                print(f"  note: {policy.name} failed some of episodes {start}..{start + k - 1}")
        return policy.predict.seconds, command.seconds + rates.seconds

    n = args.episodes
    print(f"{n} random slews (seeds {args.seed}..); ms of compute per episode:")
    print(
        "  batching               agent network + law = total   (SB3 network)   "
        "reference_replan   ratio"
    )
    for label, batch in (("all episodes at once", n), ("one episode at a time", 1)):
        net, law_s = run(agent, "CMGSteering-v0", batch)
        sb3_net, _ = run(sb3, "CMGSteering-v0", batch)
        ref_s, _ = run(ref, "CMGSlew-v1", batch)
        print(
            f"  {label:22s} {1e3 * net / n:8.2f} + {1e3 * law_s / n:6.2f} = "
            f"{1e3 * (net + law_s) / n:7.2f}   ({1e3 * sb3_net / n:8.2f})   "
            f"{1e3 * ref_s / n:12.1f}   {ref_s / (net + law_s):6.1f}x   (target >= 100x)"
        )


if __name__ == "__main__":
    main()

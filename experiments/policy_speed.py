"""A trained agent's policy step, and its share of an evaluation, measured in one run
(targets: at most 20 us per deterministic predict on one observation; less time
in the policy than in the env step when ``cmg-gym evaluate`` runs one episode at a time).

Part 1, the policy step: per agent, the time of one ``predict`` on one observation by
SB3 (``read_agent``'s torch policy, one thread, the observation normalized in numpy as
the loader did before), by a plain numpy forward pass of the same actor (one matmul and
one activation call per layer) and by ``load_policy``'s compiled path; also at a batch
of 20 (``cmg-gym benchmark``'s episodes per level). Median of repeats, after warm-up.
The agents: one of each shipped architecture and a SAC of SB3's default size (two
256-wide layers, random weights: no shipped agent is that large).

Part 2, an evaluation split: ``baselines.evaluation.evaluate`` one episode at a time,
the wall time spent in the policy's ``predict`` and in the env's ``step``, for the
compiled path and for SB3's policy.

Part 3 (``--metrics N``): every shipped agent N episodes in its own env and scenario,
through both paths: the success rates, and how far float32 rounding of the other forward
pass moves the continuous metrics.

    python experiments/policy_speed.py [--agents ppo_v1_s1 tests/data/agents/sac] [--episodes 5] [--metrics 20]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

import baselines  # noqa: F401  (registers CMGSteering-v0)
from baselines.evaluation import evaluate
from training.agents.format import POLICY_CLASSES, ObsNormalization, export_agent, read_agent
from training.agents.inference import ActorSpec, rounding_bound
from training.agents.loading import PRETRAINED_DIR, load_policy
from training.agents.memory import MemoryPolicy

ROOT = Path(__file__).resolve().parents[1]


class SB3Predict:
    """SB3's policy with the normalization in numpy: how agents acted before the compiled path."""

    def __init__(self, agent_dir: Path) -> None:
        _, self.policy, self.norm = read_agent(agent_dir)

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        obs = np.asarray(observation, dtype=np.float32)
        if self.norm is not None:
            obs = self.norm.apply(obs).astype(np.float32)
        return self.policy.predict(obs, state, episode_start, deterministic)


class NumpyPredict:
    """The same actor as plain numpy calls: one matmul and one activation per layer."""

    _ACT = {"Tanh": np.tanh, "ReLU": lambda x: np.maximum(x, 0), "Identity": lambda x: x}

    def __init__(self, spec: ActorSpec, norm: ObsNormalization | None) -> None:
        self.spec, self.norm = spec, norm
        self.layers = [(lay.weight, lay.bias, self._ACT[lay.activation]) for lay in spec.layers]

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        x = np.asarray(observation, dtype=np.float32)
        if self.norm is not None:
            x = self.norm.apply(x).astype(np.float32)
        for w, b, act in self.layers:
            x = act(x @ w + b)
        if self.spec.squash:
            x = self.spec.low + 0.5 * (np.tanh(x) + 1) * (self.spec.high - self.spec.low)
        return np.clip(x, self.spec.low, self.spec.high), state


class Timed:
    """Sum of the wall time spent in a wrapped callable."""

    def __init__(self, fn: Any) -> None:
        self.fn, self.seconds, self.calls = fn, 0.0, 0

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        t0 = time.perf_counter()
        try:
            return self.fn(*args, **kwargs)
        finally:
            self.seconds += time.perf_counter() - t0
            self.calls += 1


def per_call_us(fn: Any, calls: int, repeats: int = 7) -> float:
    """Median over ``repeats`` of the mean time of ``calls`` calls, in microseconds."""
    fn()
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        runs.append((time.perf_counter() - t0) / calls)
    return 1e6 * statistics.median(runs)


def default_size_sac(out: Path) -> Path:
    """A SAC agent with SB3's default actor (two 256-wide layers), random weights, saved
    in the safe format (the CMGSlew-v0 spaces, a unit normalization)."""
    env = gym.make("CMGSlew-v0")
    torch.manual_seed(0)
    policy = POLICY_CLASSES["sac"](env.observation_space, env.action_space, lambda _: 1e-3)
    n = env.observation_space.shape[0]
    norm = ObsNormalization(np.zeros(n), np.ones(n), 10.0, 1e-8, 1.0)
    export_agent(policy, "sac", out, env_id="CMGSlew-v0", env_kwargs={"scenario": "paper"},
                 normalization=norm, num_timesteps=0)  # fmt: skip
    return out


def step_table(agents: dict[str, Path]) -> None:
    print("policy step, one deterministic predict (us per call; median of 7 runs):")
    print(f"  {'agent':18s} {'actor':16s} {'batch':>5s} {'SB3':>8s} {'numpy':>8s} "
          f"{'compiled':>9s}  {'SB3/compiled':>12s}  max |numpy - compiled| / rounding")  # fmt: skip
    for name, path in agents.items():
        compiled = load_policy(path)
        # a memory agent (MemoryPolicy): the compiled side is timed with its memory, on the
        # env's observations, as a user calls it; SB3 and numpy get the network's input
        memory = compiled.memory if isinstance(compiled, MemoryPolicy) else None
        agent = compiled.inner if memory is not None else compiled
        agent = getattr(agent, "agent", agent)  # a residual agent: its network alone
        sb3, numpy_path = SB3Predict(path), NumpyPredict(agent.actor.spec, agent.normalization)
        space = agent.metadata.observation_space
        width = space.shape[0] // (memory.slots if memory is not None else 1)
        widths = "x".join(str(lay.weight.shape[1]) for lay in agent.actor.spec.layers[:-1])
        arch = f"{agent.metadata.algo} {widths}" + (f" +{memory.kind}" if memory else "")
        for batch in (1, 20):
            raw = np.random.default_rng(1).uniform(
                space.low[:width], space.high[:width], (batch, width)
            )
            raw = raw.astype(np.float32)
            obs = raw if memory is None else memory.input(memory.start(raw))
            one, raw_one = (obs[0], raw[0]) if batch == 1 else (obs, raw)
            calls = 400 if batch == 1 else 100
            t_sb3, t_np = (
                per_call_us(lambda f=policy.predict, o=one: f(o), k * calls)
                for policy, k in ((sb3, 1), (numpy_path, 4))
            )
            t_c = per_call_us(lambda f=compiled.predict, o=raw_one: f(o), 4 * calls)
            diff = np.abs(numpy_path.predict(obs)[0] - agent.predict(obs)[0])
            worst = float(np.max(diff / rounding_bound(agent.actor, obs)))
            print(f"  {name:18s} {arch:16s} {batch:5d} {t_sb3:8.1f} {t_np:8.1f} {t_c:9.2f}  "
                  f"{t_sb3 / t_c:11.0f}x  {worst:.3f}")  # fmt: skip
    print("  target: <= 20 us at batch 1 (compiled)")


def evaluation_split(agents: dict[str, Path], episodes: int) -> None:
    print(f"\nevaluate, one episode at a time ({episodes} episodes): time per step in the "
          "policy's predict and in the env's step (us)")  # fmt: skip
    print(f"  {'agent':18s} {'path':9s} {'policy':>8s} {'env step':>9s} {'policy/env':>10s}")
    make_vec = gym.make_vec
    env_step = Timed(None)

    def timed_make_vec(*args: Any, **kwargs: Any) -> Any:
        env = make_vec(*args, **kwargs)
        env_step.fn = env.step
        env.step = env_step  # the instance attribute is what evaluate's loop calls
        return env

    gym.make_vec = timed_make_vec
    try:
        for name, path in agents.items():
            compiled = load_policy(path)
            meta = compiled.metadata
            kwargs = {k: v for k, v in meta.env_kwargs.items() if k != "scenario"}
            scenario = meta.env_kwargs.get("scenario", "paper")
            for label, policy in (("compiled", compiled), ("SB3", _with_base(compiled, path))):
                predict = Timed(policy.predict)
                policy.predict = predict
                env_step.seconds = env_step.calls = 0
                for i in range(episodes):
                    evaluate(policy, scenario, 1, i, kwargs, False, env_id=meta.env_id)
                p_us = 1e6 * predict.seconds / predict.calls
                e_us = 1e6 * env_step.seconds / env_step.calls
                print(f"  {name:18s} {label:9s} {p_us:8.1f} {e_us:9.1f} {p_us / e_us:10.2f}")
    finally:
        gym.make_vec = make_vec
    print("  target: policy/env < 1 (compiled)")


def _with_base(compiled: Any, path: Path) -> Any:
    """SB3's policy in the place of the compiled one (inside the residual policy if any)."""
    from training.agents.residual import ResidualPolicy

    if isinstance(compiled, MemoryPolicy):  # the same memory around SB3's network
        return MemoryPolicy(_with_base(compiled.inner, path), compiled.memory.kind)
    sb3 = SB3Predict(path)
    if isinstance(compiled, ResidualPolicy):
        return ResidualPolicy(compiled.base, sb3, compiled.scale)
    return sb3


def metric_shifts(episodes: int) -> None:
    """Every shipped agent in its own env and scenario, through the compiled path and
    through SB3's policy: success rates and the largest change of continuous metrics."""
    from training.agents.loading import shipped_agents

    print(f"\nevery shipped agent, {episodes} episodes (seeds 0..) in its own env: compiled "
          "path against SB3's policy")  # fmt: skip
    keys = ("final_error_deg", "min_singularity_measure", "gimbal_effort_rad2_per_s",
            "episode_return")  # fmt: skip
    print(f"  {'agent':18s} {'success SB3 / compiled':>23s}  largest |change| of "
          + ", ".join(keys))  # fmt: skip
    for path in shipped_agents():
        compiled = load_policy(path)
        meta = compiled.metadata
        kwargs = {k: v for k, v in meta.env_kwargs.items() if k != "scenario"}
        scenario = meta.env_kwargs.get("scenario", "paper")
        runs = [
            evaluate(policy, scenario, episodes, 0, kwargs, False, env_id=meta.env_id)
            for policy in (_with_base(compiled, path), compiled)
        ]
        old, new = runs
        changes = [
            max(
                abs((a[k] or 0.0) - (b[k] or 0.0))
                for a, b in zip(old.episodes, new.episodes, strict=True)
            )
            for k in keys
        ]
        print(f"  {path.name:18s} {old.aggregate['success_rate']:>10.0%} / "
              f"{new.aggregate['success_rate']:<10.0%}  "
              + ", ".join(f"{c:.2g}" for c in changes))  # fmt: skip


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--agents", nargs="+",
                   default=["ppo_v1_s1", "ppo_steering_s1", "ppo_families_student_s1"],
                   help="shipped agents (names under training/pretrained) or agent directories")  # fmt: skip
    p.add_argument("--episodes", type=int, default=5)
    p.add_argument("--metrics", type=int, default=0, metavar="N",
                   help="also evaluate every shipped agent N episodes both ways")  # fmt: skip
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    agents = {
        Path(n).name: Path(n) if Path(n).is_dir() else PRETRAINED_DIR / n for n in args.agents
    }
    with tempfile.TemporaryDirectory() as tmp:
        step_table({**agents, "sac 256x256": default_size_sac(Path(tmp) / "sac256")})
    evaluation_split(agents, args.episodes)
    if args.metrics:
        metric_shifts(args.metrics)


if __name__ == "__main__":
    main()

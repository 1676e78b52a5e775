"""The shipped agents by name: what each is for and its headline figures (``cmg-gym agents``).

The agents installed with the package live in ``training/pretrained/<name>/`` (the safe
format, :mod:`training.agents.format`); :func:`training.agents.load_policy` and
``cmg-gym evaluate --policy NAME`` take a name as well as a path. Everything here reads
JSON only (``agent.json``, ``summary.json``, ``COMMAND``): no torch, nothing unpickled.
"""

from __future__ import annotations

import argparse
import re
from dataclasses import asdict, dataclass
from pathlib import Path

from cmg_gym.io import read_json_object, write_json
from training.agents.loading import PRETRAINED_DIR, shipped_agents

PURPOSES = {
    "ppo_v1": "nominal slews in CMGSlew-v1 (random and yaw-offset starts); PPO from scratch. "
    "Seed 0 fails the nominal level of every benchmark family: pick s2 (or s1)",
    "ppo_steering": "the null motion of CMGSteering-v0, where the Eq. (18) law sets the "
    "torque; PPO",
    "ppo_families_student": "the benchmark's task families (model errors, disturbances, "
    "faults, sensing, servo lag); a student of the privileged teacher (behaviour cloning, "
    "DAgger), its last 4 observations as memory",
}
"""What each shipped config's agents are for, by the config's file name (``--config``)."""


@dataclass(frozen=True)
class ShippedAgent:
    """One shipped agent, as ``cmg-gym agents`` lists it (figures from its summary.json:
    the training run's final evaluation and its paper-slew check)."""

    name: str
    env_id: str
    algo: str
    config: str
    purpose: str
    timesteps: int
    wall_time_s: float
    eval_success_rate: float
    eval_episodes: int
    paper_final_error_deg: float
    paper_min_singularity_measure: float
    command: str


def _config_stem(command: str) -> str:
    match = re.search(r"--config\s+(\S+)", command)
    return Path(match.group(1)).stem if match else ""


def shipped_agent(path: Path) -> ShippedAgent:
    """The listing of the shipped agent in directory ``path``."""
    agent = read_json_object(path / "agent.json", "agents")
    summary = (
        read_json_object(path / "summary.json", "agents")
        if (path / "summary.json").is_file()
        else {}
    )
    command = (path / "COMMAND").read_text().splitlines()[0] if (path / "COMMAND").is_file() else ""
    config = _config_stem(command)
    return ShippedAgent(
        name=path.name,
        env_id=str(agent["env_id"]),
        algo=str(agent["algo"]),
        config=config,
        purpose=PURPOSES.get(config, ""),
        timesteps=int(agent.get("num_timesteps") or 0),
        wall_time_s=float(summary.get("wall_time_s", float("nan"))),
        eval_success_rate=float(summary.get("final_eval_success_rate", float("nan"))),
        eval_episodes=int(summary.get("final_eval_episodes", 0)),
        paper_final_error_deg=float(summary.get("paper_final_error_deg", float("nan"))),
        paper_min_singularity_measure=float(
            summary.get("paper_min_singularity_measure", float("nan"))
        ),
        command=command,
    )


def list_shipped(root: Path = PRETRAINED_DIR) -> list[ShippedAgent]:
    """Every shipped agent with an ``agent.json`` under ``root``, by name."""
    return [shipped_agent(p) for p in shipped_agents(root) if (p / "agent.json").is_file()]


def _steps(timesteps: int) -> str:
    # The families students learn from the teacher only (BC, DAgger): no env steps of RL.
    return f"{timesteps / 1e6:.1f}M" if timesteps else "no RL"


def table(agents: list[ShippedAgent]) -> str:
    """The human listing: one row per agent, then what each config is for."""
    header = (
        f"{'name':<26} {'env id':<15} {'algo':<5} {'steps':>6} {'wall':>7}  "
        f"{'eval success':>12}  {'paper error':>11}  {'paper min m':>11}"
    )
    rows = [header, "-" * len(header)]
    for a in agents:
        rows.append(
            f"{a.name:<26} {a.env_id:<15} {a.algo:<5} {_steps(a.timesteps):>6} "
            f"{a.wall_time_s / 60:>5.1f}min  "
            f"{a.eval_success_rate:>7.0%} of {a.eval_episodes:<2}  "
            f"{a.paper_final_error_deg:>7.3f} deg  {a.paper_min_singularity_measure:>11.3g}"
        )
    rows.append("")
    for config in dict.fromkeys(a.config for a in agents):
        rows.append(f"{config}: {PURPOSES.get(config, '(no description)')}")
    rows.append("")
    rows.append(
        "eval success: the training run's final evaluation (its fixed seeds); paper: the "
        "paper's slew, one episode. Use one by name: cmg-gym evaluate --policy NAME"
    )
    return "\n".join(rows)


def run(args: argparse.Namespace) -> int:
    """The ``agents`` subcommand."""
    agents = list_shipped()
    print(table(agents))
    if args.json:
        write_json(args.json, {"agents": [asdict(a) for a in agents]})
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``cmg-gym agents``."""
    p = subparsers.add_parser(
        "agents",
        help="list the shipped agents (name, env id, what each is for, headline figures)",
        description="The agents installed with cmg-gym, usable by name: "
        "cmg-gym evaluate --policy NAME, training.agents.load_policy(NAME).",
    )
    p.add_argument("--json", default=None, metavar="PATH", help="also write the list as JSON")
    p.set_defaults(func=run)

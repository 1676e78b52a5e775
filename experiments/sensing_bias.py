"""How far each policy closes its loop on a biased attitude measurement: at a sensing
family level, the final true attitude error beside the final *measured* one.

Under an attitude bias ``b`` (a fixed rotation of ``attitude_bias_deg`` about a random
axis per episode) a controller that drives the measured error to zero ends ``|b|`` from
the target; one that leaves measured error ends elsewhere. The success tolerance is
1 deg, the bias at level 1 is 1 deg: the reference sits on the edge. Each policy (a
classical name or an agent directory) flies ``--episodes`` episodes of the level's env
(the family's env kwargs), episode ``i`` seeded ``--seed + i``: the benchmark's cells of
the level with the default seed and 20 episodes::

    .venv/bin/python experiments/sensing_bias.py reference runs/fam_cubic_s2 --level 1
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("policies", nargs="+", help="classical names or agent directories")
    p.add_argument(
        "--level", type=float, default=1.0, help="the sensing level (attitude bias, deg)"
    )
    p.add_argument("--seed", type=int, default=2000000)
    p.add_argument("--episodes", type=int, default=20)
    args = p.parse_args(argv)

    import warnings

    import gymnasium as gym

    import cmg_gym  # noqa: F401  (registers the env ids)
    from baselines.families import FAMILIES
    from baselines.policies import POLICY_NAMES, make_policy
    from training.agents.loading import EnvMismatchWarning, load_policy

    fam = FAMILIES["sensing"]
    kwargs = fam.kwargs(args.level)
    env = gym.make("CMGSlew-v1", scenario=fam.scenario, **kwargs)
    config = env.unwrapped.config
    print(f"sensing {args.level:g}: {kwargs}; {args.episodes} episodes seeded {args.seed} + i")
    for name in args.policies:
        if name in POLICY_NAMES:
            policy = make_policy(name, config)
        elif Path(name).is_dir():
            # the level's features are the point: an agent trained without them acts here
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", EnvMismatchWarning)
                policy = load_policy(name, config, env_id="CMGSlew-v1",
                                     allow_env_mismatch=set(kwargs))  # fmt: skip
        else:
            raise SystemExit(f"{name}: neither a classical policy nor an agent directory")
        true, measured = [], []
        for i in range(args.episodes):
            obs, info = env.reset(seed=args.seed + i)
            state, start, done = None, np.array([True]), False
            while not done:
                action, state = policy.predict(obs[None], state, start, True)
                start = np.array([False])
                obs, _, terminated, truncated, info = env.step(action[0])
                done = terminated or truncated
            e = obs[0:4]  # the measured error quaternion (CMGSlew-v1's first entries)
            measured.append(np.degrees(2.0 * np.arctan2(np.linalg.norm(e[1:]), abs(e[0]))))
            true.append(info["attitude_error_deg"])
        t, m = np.asarray(true), np.asarray(measured)
        print(f"{name}: final true error median {np.median(t):.3f} deg, measured "
              f"{np.median(m):.3f} deg; true error < 1 deg in {np.mean(t < 1.0):.0%}")  # fmt: skip
    return 0


if __name__ == "__main__":
    np.seterr(all="ignore")
    raise SystemExit(main())

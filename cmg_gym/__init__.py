"""cmg-gym: a rigid spacecraft with a 4-CMG pyramid as a Gymnasium environment.

``import cmg_gym`` registers ``CMGSlew-v0`` and ``CMGSlew-v1`` (same dynamics; v1's
observation and reward pay for precision, rest, singularity margin and gimbal return)::

    env = gymnasium.make("CMGSlew-v1")
    envs = gymnasium.make_vec("CMGSlew-v1", num_envs=64)  # the native batched twin
"""

import warnings

from gymnasium.envs.registration import register

from cmg_gym.params import CMGCluster, Integrator, Maneuver, Spacecraft

__all__ = ["CMGCluster", "Integrator", "Maneuver", "Spacecraft"]
__version__ = "0.1.0"

register(
    id="CMGSlew-v0",
    entry_point="cmg_gym.env:CMGSlewEnv",
    vector_entry_point="cmg_gym.vector_env:CMGSlewVectorEnv",
    max_episode_steps=None,
)

register(
    id="CMGSlew-v1",
    entry_point="cmg_gym.env:CMGSlewV1Env",
    vector_entry_point="cmg_gym.vector_env:CMGSlewV1VectorEnv",
    max_episode_steps=None,
)

# v0 is not deprecated: it stays, bit for bit, as the benchmark its agents and reports were
# measured on. Gymnasium warns on every make("CMGSlew-v0") once a v1 exists; not for ours.
warnings.filterwarnings("ignore", message=r".*CMGSlew-v0 is out of date.*")

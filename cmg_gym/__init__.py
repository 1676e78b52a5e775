"""cmg-gym: a rigid spacecraft with a 4-CMG pyramid as a Gymnasium environment.

``import cmg_gym`` registers every env id of the package: ``CMGSlew-v0`` and
``CMGSlew-v1`` (same dynamics; v1's observation and reward pay for precision, rest,
singularity margin and gimbal return) and ``CMGSteering-v0`` (the Eq. (18) law sets the
torque, the agent the null motion; it lives in :mod:`baselines.steering_env` and is
registered here by its entry-point string, so ``cmg_gym`` imports nothing above it)::

    env = gymnasium.make("CMGSlew-v1")  # or gymnasium.make("cmg_gym:CMGSlew-v1")
    envs = gymnasium.make_vec("CMGSlew-v1", num_envs=64)  # the native batched twin
"""

import warnings

from gymnasium.envs.registration import register

from cmg_gym.params import CMGCluster, Integrator, Maneuver, Spacecraft

__all__ = ["CMGCluster", "Integrator", "Maneuver", "Spacecraft"]
__version__ = "0.2.0"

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

register(
    id="CMGSteering-v0",
    entry_point="baselines.steering_env:CMGSteeringEnv",
    vector_entry_point="baselines.steering_env:CMGSteeringVectorEnv",
    max_episode_steps=None,
)

# v0 is not deprecated: it stays, bit for bit, as the benchmark its agents and reports were
# measured on. Gymnasium warns on every make("CMGSlew-v0") once a v1 exists; not for ours.
warnings.filterwarnings("ignore", message=r".*CMGSlew-v0 is out of date.*")

"""Classical CMG steering: the paper's reference controller and the well-known
local steering laws, as policies with SB3's ``predict`` interface.

Depends on ``cmg_gym`` (and numpy/scipy) only.

``import baselines`` registers ``CMGSteering-v0`` (:mod:`baselines.steering_env`): the
steering task, in which the Eq. (18) regulator sets the torque and an agent the null
motion.
"""

from gymnasium.envs.registration import register

import cmg_gym  # noqa: F401  (registers CMGSlew-v0/v1, which CMGSteering-v0 builds on)

register(
    id="CMGSteering-v0",
    entry_point="baselines.steering_env:CMGSteeringEnv",
    vector_entry_point="baselines.steering_env:CMGSteeringVectorEnv",
    max_episode_steps=None,
)

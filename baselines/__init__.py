"""Classical CMG steering: the paper's reference controller and the well-known
local steering laws, as policies with SB3's ``predict`` interface.

Depends on ``cmg_gym`` (and numpy/scipy) only.

``CMGSteering-v0`` (:mod:`baselines.steering_env`), the steering task in which the
Eq. (18) regulator sets the torque and an agent the null motion, is registered by
``import cmg_gym`` (so ``gym.make("cmg_gym:CMGSteering-v0")`` and, as before,
``gym.make("baselines:CMGSteering-v0")`` both work).
"""

import cmg_gym  # noqa: F401  (registers every env id, CMGSteering-v0 included)

"""``training.residual.ResidualWrapper``: the name RL Zoo configs and the runs they wrote
record as their ``env_wrapper`` (a string in ``config.yml`` files that outlive this
layout). The wrapper lives in :mod:`training.learning.residual`."""

from training.learning.residual import ResidualWrapper

__all__ = ["ResidualWrapper"]

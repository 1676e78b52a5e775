"""Learning agents: ``cmg-gym train`` (SB3 from RL Zoo style configs), learning from the
expert, residual RL, hyperparameter search, and training at scale.

Needs the ``train`` extra (SB3, torch). Modules: :mod:`~training.learning.train` (runs,
checkpoints, resume, the final evaluation), :mod:`~training.learning.vec_env` (SB3's
``VecEnv`` over the native batched envs), :mod:`~training.learning.imitation` (behaviour
cloning, DAgger), :mod:`~training.learning.privileged` (the privileged teacher),
:mod:`~training.learning.demos` (``cmg-gym demos``), :mod:`~training.learning.residual`
(residual RL's training env), :mod:`~training.learning.tune` (``cmg-gym tune``: Optuna,
its workers on Ray), :mod:`~training.learning.cluster` (training seeds on Ray),
:mod:`~training.learning.rllib` (RLlib's PPO), :mod:`~training.learning.throughput`
(training throughput for ``cmg-gym bench``).
"""

"""Trained agents on the cmg-gym envs, and their measurement against the classical
controllers of ``baselines``.

Three sub-packages, imports pointing one way (``evaluation`` -> ``learning`` ->
``agents``): :mod:`training.agents` (a trained agent as an artifact: format, loading by
name or path, torch-free inference, ONNX export, SB3/Zoo/SBX import; needs neither
torch nor SB3), :mod:`training.learning` (``cmg-gym train``, imitation, residual RL,
tuning, Ray and RLlib; the ``train`` extra) and :mod:`training.evaluation`
(``cmg-gym compare`` and ``cmg-gym benchmark``). :mod:`training.cli` registers ``train``
and ``compare``; :mod:`training.ship` is the maintainers' tool that ships agents into
``training/pretrained/``.
"""

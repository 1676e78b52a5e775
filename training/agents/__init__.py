"""A trained agent as an artifact: its safe file format, loading it by name or path, its
torch-free inference, export (ONNX) and import (SB3, RL Zoo, SBX).

Needs neither torch nor SB3 to load and run an agent in the safe format. The loading
API of :mod:`training.agents.loading` is importable from here, where it was before the
package had sub-modules::

    from training.agents import load_policy
    policy = load_policy("ppo_v1_s2")  # a shipped agent by name, or an agent directory

Modules: :mod:`~training.agents.format` (the safe format: ``agent.json``,
``policy.safetensors``, ``normalization.json``), :mod:`~training.agents.loading`
(:func:`load_policy` and friends), :mod:`~training.agents.shipped` (the shipped agents,
``cmg-gym agents``), :mod:`~training.agents.inference` (the compiled forward pass),
:mod:`~training.agents.memory` (what a student remembers),
:mod:`~training.agents.action_map` (from the agent's output to the env's action), :mod:`~training.agents.residual`
(a classical base policy plus a learned correction), :mod:`~training.agents.sb3_files`
(what SB3's files record), :mod:`~training.agents.convert` (SB3/Zoo runs into the safe
format), :mod:`~training.agents.export` (``cmg-gym export``: ONNX), and
:mod:`~training.agents.sbx` (SBX agents).
"""

from training.agents.loading import (
    PRETRAINED_DIR,
    ActingEnv,
    EnvMismatchWarning,
    UnsafeAgentWarning,
    acting_env,
    agent_path,
    cmg_env_ids,
    config_kwargs,
    env_mismatch,
    load_agent,
    load_agent_files,
    load_model,
    load_policy,
    shipped_agents,
    shipped_names,
    trained_env,
)

__all__ = [
    "PRETRAINED_DIR",
    "ActingEnv",
    "EnvMismatchWarning",
    "UnsafeAgentWarning",
    "acting_env",
    "agent_path",
    "cmg_env_ids",
    "config_kwargs",
    "env_mismatch",
    "load_agent",
    "load_agent_files",
    "load_model",
    "load_policy",
    "shipped_agents",
    "shipped_names",
    "trained_env",
]

"""SBX agents (Stable Baselines Jax: SB3's algorithms in JAX) in the safe agent format.

SBX's SAC keeps its networks as flax parameters; :func:`sac_state_dict` renames them to
the ``state_dict`` of SB3's ``SACPolicy`` of the same architecture (a flax ``Dense``
kernel is ``(in, out)``, torch's ``Linear`` weight ``(out, in)``; the critics of SBX's
``vmap`` are stacked on a leading axis), so that :func:`export_sbx_sac` writes an agent
that :func:`training.agents.format.read_agent` rebuilds in SB3 and
:mod:`training.agents.inference` runs, without JAX. Actor: ``Dense_0 .. Dense_{K-1}`` (the
hidden layers), ``Dense_K`` (the mean), ``Dense_{K+1}`` (the log std); its deterministic
action is ``tanh`` of the mean rescaled to the box, as SB3's.

Only what SB3's ``SACPolicy`` can hold converts: SBX's default ``SquashedGaussianActor``
and ``VectorCritic``, without layer norm or dropout (SB3's critics have neither), without
gSDE, with an activation SB3 has under the same definition; anything else is a
``ValueError`` naming it. JAX and SBX are needed only to hold the model being exported.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from training.agents.format import ObsNormalization, agent_json, write_agent_files

_ACTIVATIONS = {
    "relu": "ReLU",
    "tanh": "Tanh",
    "elu": "ELU",
    "leaky_relu": "LeakyReLU",  # flax's default negative slope 0.01, torch's too
    "silu": "SiLU",
    "swish": "SiLU",
    "sigmoid": "Sigmoid",
}
"""flax activations by name, and their torch module of the same definition (flax's
``gelu`` is the tanh approximation by default, torch's the exact one: not admitted)."""


def _activation_name(fn: Any) -> str:
    name = getattr(fn, "__name__", None) or getattr(getattr(fn, "fun", None), "__name__", "")
    if name not in _ACTIVATIONS:
        raise ValueError(
            f"export: SBX activation {name or fn!r} has no SB3 equivalent here; "
            f"known: {', '.join(sorted(_ACTIVATIONS))}"
        )
    return _ACTIVATIONS[name]


def _dense(
    params: dict[str, Any], name: str, index: int | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """(torch weight ``(out, in)``, bias) of a flax Dense (of critic ``index`` if stacked)."""
    kernel, bias = np.asarray(params[name]["kernel"]), np.asarray(params[name]["bias"])
    if index is not None:
        kernel, bias = kernel[index], bias[index]
    return np.ascontiguousarray(kernel.T, dtype=np.float32), np.asarray(bias, dtype=np.float32)


def sac_state_dict(policy: Any) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """``(policy_kwargs, state_dict)`` of SB3's ``SACPolicy`` equal to an SBX SAC policy."""
    from sbx.common.policies import SquashedGaussianActor, VectorCritic

    if type(policy.actor) is not SquashedGaussianActor or type(policy.qf) is not VectorCritic:
        raise ValueError(
            f"export: SBX {type(policy).__name__} with {type(policy.actor).__name__} and "
            f"{type(policy.qf).__name__}: only SquashedGaussianActor and VectorCritic convert"
        )
    if policy.layer_norm or policy.dropout_rate:
        raise ValueError("export: SBX critics with layer norm or dropout have no SB3 equivalent")
    if policy.use_sde:
        raise ValueError("export: SBX SAC with gSDE has no SB3 equivalent here")
    pi, qf = list(policy.net_arch_pi), list(policy.net_arch_qf)
    actor = policy.actor_state.params["params"]
    state: dict[str, np.ndarray] = {}
    for k in range(len(pi)):
        state[f"actor.latent_pi.{2 * k}.weight"], state[f"actor.latent_pi.{2 * k}.bias"] = _dense(
            actor, f"Dense_{k}"
        )
    state["actor.mu.weight"], state["actor.mu.bias"] = _dense(actor, f"Dense_{len(pi)}")
    state["actor.log_std.weight"], state["actor.log_std.bias"] = _dense(
        actor, f"Dense_{len(pi) + 1}"
    )
    critics = {"critic": policy.qf_state.params, "critic_target": policy.qf_state.target_params}
    for prefix, params in critics.items():
        layers = params["params"]["VmapContinuousCritic_0"]
        for i in range(policy.n_critics):
            for k in range(len(qf) + 1):
                w, b = _dense(layers, f"Dense_{k}", i)
                state[f"{prefix}.qf{i}.{2 * k}.weight"], state[f"{prefix}.qf{i}.{2 * k}.bias"] = (
                    w,
                    b,
                )
    kwargs = {
        "net_arch": {"pi": pi, "qf": qf},
        "activation_fn": _activation_name(policy.activation_fn),
        "n_critics": int(policy.n_critics),
        "share_features_extractor": False,
    }
    return kwargs, state


def export_sbx_sac(
    model: Any,
    out_dir: str | Path,
    *,
    env_id: str,
    env_kwargs: dict[str, Any],
    residual: str | None = None,
    residual_scale: float | None = None,
) -> Path:
    """Write an SBX ``SAC`` model (with its ``VecNormalize`` statistics, if its env has
    them) to ``out_dir`` in the safe agent format. Returns ``out_dir``."""
    kwargs, state = sac_state_dict(model.policy)
    meta = agent_json(
        "sac",
        env_id=env_id,
        env_kwargs=env_kwargs,
        policy_kwargs=kwargs,
        observation_space=model.observation_space,
        action_space=model.action_space,
        num_timesteps=model.num_timesteps,
        residual=residual,
        residual_scale=residual_scale,
    )
    normalization = ObsNormalization.from_vec_normalize(model.get_vec_normalize_env())
    return write_agent_files(out_dir, meta, state, normalization)

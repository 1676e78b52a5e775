"""Trained agents at inference without torch: an SB3 actor as one compiled forward pass.

:func:`actor_from_state` reads the actor of an SB3 policy (PPO's ``ActorCriticPolicy``,
``SACPolicy``, ``TD3Policy``) from its ``state_dict`` as numpy arrays (what
:func:`training.agents.format.read_agent_files` returns) and the safe format's
``policy_kwargs`` (``net_arch``, ``activation_fn``, ``use_sde``, ``squash_output``,
``clip_mean``); every layer's shape is checked against them. :class:`MlpActor` runs it:
one numba-compiled call per ``predict`` does the observation normalization of
``VecNormalize`` (in float64, as SB3 computes it), the dense layers (float32, as torch
holds them) and the deterministic action of SB3's ``predict``:

* PPO: the Gaussian's mean, clipped to the action box (with gSDE and
  ``squash_output``: ``tanh`` of the mean, rescaled to the box);
* SAC: ``tanh`` of the actor's mean (with gSDE first clipped to ``+-clip_mean``),
  rescaled from [-1, 1] to the box;
* TD3: the actor's ``tanh`` output rescaled to the box;

then the agent's action map (:mod:`training.agents.action_map`), where it records one:
``s a`` or ``a (s + (1 - s) a^2)`` in float32, clipped to [-1, 1], in the same order of
operations as :meth:`ActionMap.apply` (so the two agree to the bit).

Why compiled and not numpy: at batch 1 the work is a few thousand multiply-adds, and
numpy's per-call overhead (one call per layer, activation and normalization step)
costs more than the arithmetic; ``experiments/policy_speed.py`` measures both beside SB3's
``predict``. Each output sums its inputs in one fixed order whatever the batch, so an
observation gets the same action alone or in any batch (tested to the bit). Actions
equal SB3's to float32 rounding (the sums run in another order than torch's; the scale of
that rounding at an observation is :func:`rounding_bound`), tested over 10^4
observations for every shipped agent.

:class:`AgentPolicy` is the ``Policy`` (``predict(observation, state, episode_start,
deterministic)``) around an actor. Actors share one method, ``act(obs, state,
episode_start) -> (actions, state)`` on a batch of flat float32 observations, so that a
recurrent actor (an LSTM's ``(h, c)`` per env as the state, reset where
``episode_start``) or an observation-history one fits beside :class:`MlpActor` without
changing the policy or the loaders.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np
from gymnasium import spaces

from training.agents.action_map import IDENTITY, ActionMap
from training.agents.format import ACTIVATION_NAMES, AgentMetadata, ObsNormalization

_LIPSCHITZ = {"GELU": 1.13, "SiLU": 1.1}
"""Largest slope of the activations steeper than 1 somewhere (the others: at most 1)."""
ACTIVATION_CODES = {name: code for code, name in enumerate(ACTIVATION_NAMES)}
"""The compiled kernel's code for each activation the format admits."""

_READ_KWARGS = {
    "ppo": {"net_arch", "activation_fn", "use_sde", "squash_output"},
    "sac": {"net_arch", "activation_fn", "use_sde", "clip_mean"},
    "td3": {"net_arch", "activation_fn"},
}
"""The policy arguments that shape each algorithm's deterministic action."""
_IGNORED_KWARGS = {
    "normalize_images",  # image observations only; the format admits Box vectors
    "features_extractor_class",  # FlattenExtractor only (the format's allowlist): no weights
    "features_extractor_kwargs",
    "share_features_extractor",
    "optimizer_class",
    "optimizer_kwargs",
    "ortho_init",
    "log_std_init",  # the exploration noise: not in the deterministic action
    "full_std",
    "use_expln",
    "n_critics",
}
"""Policy arguments that do not change the deterministic action (training only)."""


@dataclass(frozen=True)
class Dense:
    """One fully connected layer ``activation(x @ weight + bias)``."""

    weight: np.ndarray
    """``(in, out)`` float32, C-contiguous (torch's ``(out, in)`` transposed, so that the
    kernel's inner loop runs over contiguous outputs)."""
    bias: np.ndarray
    """``(out,)`` float32."""
    activation: str
    """A name of :data:`training.agents.format.ACTIVATION_NAMES` (the output layer's is
    ``"Identity"``)."""


def _net_arch_pi(algo: str, net_arch: Any, where: str) -> list[int]:
    """The actor's hidden layer sizes from ``net_arch`` as SB3 reads it per algorithm."""
    if isinstance(net_arch, dict):
        if algo != "ppo" and "pi" not in net_arch:
            raise ValueError(f"{where}: policy_kwargs.net_arch needs a 'pi' entry")
        sizes = net_arch.get("pi", [])
    else:
        sizes = net_arch
    if not isinstance(sizes, list) or not all(
        isinstance(n, int) and not isinstance(n, bool) and n > 0 for n in sizes
    ):
        raise ValueError(
            f"{where}: policy_kwargs.net_arch must give the actor's layers as positive "
            f"integers, got {net_arch!r}"
        )
    return sizes


def _layer(
    state: dict[str, np.ndarray], key: str, n_in: int, n_out: int, activation: str, where: str
) -> Dense:
    try:
        weight, bias = state[f"{key}.weight"], state[f"{key}.bias"]
    except KeyError as exc:
        raise ValueError(f"{where} does not fit the architecture: no {exc.args[0]!r}") from None
    for name, arr, shape in (("weight", weight, (n_out, n_in)), ("bias", bias, (n_out,))):
        if arr.shape != shape:
            raise ValueError(
                f"{where} does not fit the architecture: {key}.{name} has shape "
                f"{arr.shape}, policy_kwargs and the spaces give {shape}"
            )
        if not np.issubdtype(arr.dtype, np.floating) or not np.all(np.isfinite(arr)):
            raise ValueError(f"{where}: {key}.{name} must hold finite floats")
    return Dense(
        np.ascontiguousarray(weight.T, dtype=np.float32),
        np.ascontiguousarray(bias, dtype=np.float32),
        activation,
    )


@dataclass(frozen=True)
class ActorSpec:
    """An SB3 MLP actor as data: its layers and how its output becomes the action."""

    layers: tuple[Dense, ...]
    """The hidden layers, then the output layer (``Identity``)."""
    squash: bool
    """``tanh`` and rescale from [-1, 1] to the action box (SAC, TD3, PPO with
    ``squash_output``); otherwise the output is clipped to the box (PPO)."""
    mean_clip: float
    """SAC with gSDE: the output is clipped to ``+-mean_clip`` before the ``tanh``; 0: not."""
    low: np.ndarray
    """The action box, float32, flat."""
    high: np.ndarray
    action_map: ActionMap = IDENTITY
    """Applied to the action in the box (:mod:`training.agents.action_map`)."""


def actor_from_state(
    algo: str,
    policy_kwargs: dict[str, Any],
    state: dict[str, np.ndarray],
    observation_space: spaces.Box,
    action_space: spaces.Box,
    where: str,
    action_map: ActionMap = IDENTITY,
) -> ActorSpec:
    """The actor of an SB3 policy of ``algo`` from its ``state_dict`` arrays and its
    ``policy_kwargs`` (as ``agent.json`` holds them), with ``action_map`` after it.
    ``ValueError`` starting with ``where`` (the weights file) for an argument this path
    does not know, a missing weight or one of another shape than the arguments and
    spaces give."""
    if algo not in _READ_KWARGS:
        raise ValueError(f"{where}: algo must be one of {sorted(_READ_KWARGS)}, got {algo!r}")
    unknown = set(policy_kwargs) - _READ_KWARGS[algo] - _IGNORED_KWARGS
    if unknown:
        raise ValueError(
            f"{where}: policy_kwargs {sorted(unknown)} are not understood for {algo} "
            "(they may change the action; refusing to guess)"
        )
    for key in ("net_arch", "activation_fn"):
        if key not in policy_kwargs:
            raise ValueError(f"{where}: policy_kwargs has no {key!r}")
    if policy_kwargs.get("features_extractor_kwargs"):
        raise ValueError(f"{where}: FlattenExtractor takes no features_extractor_kwargs")
    activation = policy_kwargs["activation_fn"]
    if activation not in ACTIVATION_CODES:
        raise ValueError(f"{where}: activation_fn must be one of {list(ACTIVATION_CODES)}")
    hidden = _net_arch_pi(algo, policy_kwargs["net_arch"], where)
    use_sde = bool(policy_kwargs.get("use_sde") or False)
    n_obs = math.prod(observation_space.shape)
    n_act = math.prod(action_space.shape)
    prefix, out_key = {
        "ppo": ("mlp_extractor.policy_net", "action_net"),
        "sac": ("actor.latent_pi", "actor.mu"),
        "td3": ("actor.mu", f"actor.mu.{2 * len(hidden)}"),
    }[algo]
    mean_clip = 0.0
    if algo == "sac" and use_sde:
        mean_clip = float(policy_kwargs.get("clip_mean", 2.0))
        if mean_clip > 0:  # SB3 appends a Hardtanh: the Linear becomes mu.0
            out_key = "actor.mu.0"
    sizes = [n_obs, *hidden]
    layers = [
        _layer(state, f"{prefix}.{2 * k}", sizes[k], sizes[k + 1], activation, where)
        for k in range(len(hidden))
    ]
    layers.append(_layer(state, out_key, sizes[-1], n_act, "Identity", where))
    squash = algo != "ppo" or bool(policy_kwargs.get("squash_output") or False)
    return ActorSpec(
        tuple(layers),
        squash,
        mean_clip,
        np.asarray(action_space.low, dtype=np.float32).ravel(),
        np.asarray(action_space.high, dtype=np.float32).ravel(),
        action_map,
    )


# -- the compiled forward pass -------------------------------------------------------------


# Eigen's float tanh (generic_fast_tanh_float, Eigen/src/Core/MathFunctionsImpl.h): a
# [13/6] rational function of the input clamped to +-7.905 (where tanh rounds to 1), and
# tanh(x) = x below 4e-4. Within 6 ulp of the exact tanh (libm's: 2, torch's: 1), and
# branch-free, so that LLVM vectorizes a layer's activations; libm's tanh is a call per
# value, which at 64-256 values per layer cost more than the layer's sums.
_TANH_CLAMP = np.float32(7.90531110763549805)
_TANH_P = tuple(
    np.float32(c)
    for c in (
        -2.76076847742355e-16, 2.00018790482477e-13, -8.60467152213735e-11,
        5.12229709037114e-08, 1.48572235717979e-05, 6.37261928875436e-04,
        4.89352455891786e-03,
    )
)  # fmt: skip
_TANH_Q = tuple(
    np.float32(c)
    for c in (
        1.19825839466702e-06,
        1.18534705686654e-04,
        2.26843463243900e-03,
        4.89352518554385e-03,
    )
)


@numba.njit(cache=True, inline="always", error_model="numpy")
def _tanh(x: np.float32) -> np.float32:
    c = min(max(x, -_TANH_CLAMP), _TANH_CLAMP)
    c2 = c * c
    p = _TANH_P[0]
    for coef in _TANH_P[1:]:
        p = p * c2 + coef
    q = _TANH_Q[0]
    for coef in _TANH_Q[1:]:
        q = q * c2 + coef
    return x if abs(x) < np.float32(0.0004) else (p * c) / q


@numba.njit(cache=True, inline="always", error_model="numpy")
def _activate(x: np.float32, code: int) -> np.float32:
    # Codes follow ACTIVATION_NAMES' order: ReLU, Tanh, ELU, LeakyReLU, GELU, SiLU, Sigmoid, Identity.
    if code == 0:
        return max(x, np.float32(0.0))
    if code == 1:
        return _tanh(x)
    if code == 2:  # torch's default alpha = 1
        return x if x > 0 else np.float32(math.expm1(x))
    if code == 3:  # torch's default negative_slope = 0.01
        return x if x > 0 else np.float32(0.01) * x
    if code == 4:  # exact (erf) GELU, torch's default
        return np.float32(0.5 * x * (1.0 + math.erf(x / math.sqrt(2.0))))
    if code == 5:
        return x / (np.float32(1.0) + np.exp(-x))
    if code == 6:
        return np.float32(1.0) / (np.float32(1.0) + np.exp(-x))
    return x


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _mlp_forward(
    obs, shift, scale, clip_obs, weights, biases, codes, squash, mean_clip, box, amap, out
):
    """Actions of a batch: ``out[r] = map(head(layers(normalize(obs[r]))))``; ``False``
    (and ``out`` incomplete) if an observation is not finite.

    ``obs`` (N, d) float32; ``shift``, ``scale`` (d,) float64 and ``clip_obs``: the
    normalization ``clip((obs - shift) / scale, -clip_obs, clip_obs)``; ``weights``
    ((in, out) float32) and ``biases`` tuples of the layers, ``codes`` their activations;
    ``box`` (2, a) float32: the action box's low and high rows; ``amap``: the action
    map's code (0: none, 1: linear, 2: cubic), ``s`` and ``1 - s`` as float32.
    """
    width = obs.shape[1]
    for w in weights:
        width = max(width, w.shape[1])
    x = np.empty(width, np.float32)
    h = np.empty(width, np.float32)
    low, high = box[0], box[1]
    half, one = np.float32(0.5), np.float32(1.0)
    map_code, map_s, map_c = amap
    for r in range(obs.shape[0]):
        for j in range(obs.shape[1]):
            v = obs[r, j]
            if not np.isfinite(v):
                return False
            # VecNormalize.normalize_obs: float64, then float32 for the network
            z = (np.float64(v) - shift[j]) / scale[j]
            x[j] = np.float32(min(max(z, -clip_obs), clip_obs))
        for k in range(len(weights)):
            w, b = weights[k], biases[k]
            n_in, n_out = w.shape
            for i in range(n_out):
                h[i] = b[i]
            for j in range(n_in):
                xj = x[j]
                for i in range(n_out):
                    h[i] += w[j, i] * xj
            code = codes[k]
            # The usual cases, ReLU (SAC, TD3) and Tanh (PPO), as loops LLVM vectorizes
            if code == 0:
                for i in range(n_out):
                    x[i] = max(h[i], np.float32(0.0))
            elif code == 1:
                for i in range(n_out):
                    x[i] = _tanh(h[i])
            else:
                for i in range(n_out):
                    x[i] = _activate(h[i], code)
        for i in range(out.shape[1]):
            y = x[i]
            if squash:
                if mean_clip > 0:
                    y = min(max(y, -mean_clip), mean_clip)
                # SB3's unscale_action, in its float32 order of operations (libm's
                # tanh: a few values per observation, where its accuracy counts most)
                y = low[i] + half * (np.tanh(y) + one) * (high[i] - low[i])
            y = min(max(y, low[i]), high[i])
            # The action map, in ActionMap.apply's order of operations; the box is
            # [-1, 1] where a map is recorded (the format checks it).
            if map_code == 1:
                y = min(max(map_s * y, -one), one)
            elif map_code == 2:
                y = min(max(y * (map_s + map_c * (y * y)), -one), one)
            out[r, i] = y
    return True


class MlpActor:
    """An :class:`ActorSpec` with the observation normalization, compiled (``act``).

    The normalization is ``clip((obs - obs_shift) / obs_scale, -obs_clip, obs_clip)``
    (float64 arrays: the statistics' mean and ``sqrt(var + epsilon)``; without statistics
    0, 1 and infinity).
    """

    def __init__(self, spec: ActorSpec, normalization: ObsNormalization | None) -> None:
        self.spec = spec
        self.normalization = normalization
        n_obs = spec.layers[0].weight.shape[0]
        if normalization is None:
            self.obs_shift, self.obs_scale, self.obs_clip = (
                np.zeros(n_obs),
                np.ones(n_obs),
                math.inf,
            )
        else:
            self.obs_shift = np.ascontiguousarray(normalization.mean.ravel(), dtype=np.float64)
            self.obs_scale = np.sqrt(normalization.var.ravel() + normalization.epsilon)
            self.obs_clip = float(normalization.clip_obs)
        self._weights = tuple(layer.weight for layer in spec.layers)
        self._biases = tuple(layer.bias for layer in spec.layers)
        self._codes = np.array([ACTIVATION_CODES[layer.activation] for layer in spec.layers])
        self._box = np.stack([spec.low, spec.high])
        self._mean_clip = np.float32(spec.mean_clip)
        amap = spec.action_map
        self._map = (amap.code, amap.scale32, amap.cubic32)
        self.n_obs, self.n_act = n_obs, spec.low.size

    def act(
        self, obs: np.ndarray, state: Any = None, episode_start: np.ndarray | None = None
    ) -> tuple[np.ndarray, Any]:
        """Deterministic actions ``(N, a)`` float32 for flat observations ``(N, d)``; the
        state passes through (a feed-forward actor has none). ``ValueError`` if an
        observation is NaN or infinite."""
        obs = np.ascontiguousarray(obs, dtype=np.float32)
        out = np.empty((obs.shape[0], self.n_act), dtype=np.float32)
        finite = _mlp_forward(
            obs, self.obs_shift, self.obs_scale, self.obs_clip, self._weights, self._biases,
            self._codes, self.spec.squash, self._mean_clip, self._box, self._map, out,
        )  # fmt: skip
        if not finite:
            raise ValueError("observation: contains NaN or inf")
        return out, state


def rounding_bound(actor: MlpActor, obs: np.ndarray) -> np.ndarray:
    """``(N, a)``: the scale of float32 rounding in ``actor``'s actions at observations
    ``obs`` ``(N, d)``. Machine epsilon times the magnitude each output accumulates, the
    sum of ``|weight| * |input|`` carried through the layers (times each activation's
    largest slope), times the output's rescaling to the box, plus the rounding of that
    rescaling. Two float32 implementations
    of one actor (SB3's, this one, ONNX Runtime's) differ by a small fraction of it: sums
    of many terms cancel (at the edges of the observation box the shipped agents' actions
    are ~1e-5 from the exact result in SB3 and here alike) and rounding errors add up as a
    random walk, not at their worst."""
    spec = actor.spec
    x = (np.asarray(obs, dtype=np.float32).astype(np.float64) - actor.obs_shift) / actor.obs_scale
    m = np.abs(np.clip(x, -actor.obs_clip, actor.obs_clip).astype(np.float32)).astype(np.float64)
    for layer in spec.layers:
        slope = _LIPSCHITZ.get(layer.activation, 1.0)
        m = slope * (m @ np.abs(layer.weight.astype(np.float64)) + np.abs(layer.bias))
    if spec.squash:
        low, high = spec.low.astype(np.float64), spec.high.astype(np.float64)
        # plus the rounding of the rescaling itself, of the size of the box's numbers
        m = m * 0.5 * (high - low) + np.abs(low) + np.abs(high) + (high - low)
    amap = spec.action_map
    if not amap.is_identity:
        # the map stretches the error by at most its slope, and rounds (a few ulp of 1)
        m = amap.lipschitz * m + 4.0
    return np.finfo(np.float32).eps * m


class AgentPolicy:
    """A trained agent as a ``Policy``: raw observations in, the deterministic action out.

    ``predict`` takes observations of the agent's observation shape (one or a batch) and
    returns actions in its action box. ``metadata`` says what the agent is and where it
    came from; ``env_mismatch`` lists the env kwargs that differ from its training env.
    """

    def __init__(
        self,
        actor: MlpActor,
        metadata: AgentMetadata,
        env_mismatch: dict[str, tuple[Any, Any]] | None = None,
    ) -> None:
        self.actor = actor
        self.metadata = metadata
        self.env_mismatch = dict(env_mismatch or {})
        self.normalization = actor.normalization
        self._obs_shape = tuple(metadata.observation_space.shape)
        self._act_shape = tuple(metadata.action_space.shape)

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        if not deterministic:
            raise ValueError(
                "deterministic=False: this path computes the deterministic action only; "
                "sample from the SB3 policy (training.agents.format.read_agent) instead"
            )
        obs = np.asarray(observation, dtype=np.float32)
        n = len(self._obs_shape)
        if obs.shape[obs.ndim - n :] != self._obs_shape or obs.ndim not in (n, n + 1):
            raise ValueError(
                f"observation: expected shape {self._obs_shape} or (N, *{self._obs_shape}), "
                f"got {obs.shape}"
            )
        single = obs.ndim == n
        actions, state = self.actor.act(obs.reshape(-1, self.actor.n_obs), state, episode_start)
        if single:
            return actions.reshape(self._act_shape), state
        return actions.reshape((-1, *self._act_shape)), state


def agent_policy(
    metadata: AgentMetadata,
    state: dict[str, np.ndarray],
    normalization: ObsNormalization | None,
    where: str,
    env_mismatch: dict[str, tuple[Any, Any]] | None = None,
) -> AgentPolicy:
    """The :class:`AgentPolicy` of an agent's metadata, weights and normalization (e.g.
    :func:`training.agents.format.read_agent_files`); errors start with ``where``."""
    spec = actor_from_state(
        metadata.algo,
        metadata.policy_kwargs,
        state,
        metadata.observation_space,
        metadata.action_space,
        where,
        metadata.action_map,
    )
    return AgentPolicy(MlpActor(spec, normalization), metadata, env_mismatch)

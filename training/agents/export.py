"""``cmg-gym export``: a trained agent out of this project, as an ONNX graph or in the safe
format from SB3's own files.

``cmg-gym export AGENT_DIR --onnx FILE`` writes the agent's actor as an ONNX graph for
another runtime (flight software): the observation normalization, the dense layers and
the action squashing or clipping are all inside it, exactly the forward pass of
:mod:`training.agents.inference`, from the same arrays; it needs the ``deploy`` extra (``onnx``,
``onnxruntime``) and neither torch nor SB3. After writing, the graph is run with ONNX
Runtime on 10^4 observations and checked against the compiled path to float32 rounding.

=====================  ===============================================================
opset                  :data:`OPSET` (17; ONNX's default domain only)
input                  ``observation``: float32, ``[batch, *observation_shape]``, the
                       env's raw observation (``batch`` is a dynamic axis)
output                 ``action``: float32, ``[batch, *action_shape]``, the deterministic
                       action in the env's action box (the agent's action map
                       applied); for a residual agent ``residual_action``, the correction
                       ``a_rl`` (mapped): the flight code adds it to its base law as
                       ``clip(a_base + scale * a_rl, -1, 1)`` (``a_rl`` first projected
                       onto the CMG Jacobian's null vector for ``residual_projection``
                       ``"null"``, :func:`training.agents.residual.project`)
metadata_props         ``format`` (``cmg-gym-agent-onnx``), ``algo``, ``env_id``,
                       ``env_kwargs`` (JSON), ``residual``, ``residual_scale``,
                       ``num_timesteps``, ``memory``, ``action_map`` (JSON; absent for
                       the identity), ``residual_projection`` (absent for ``"none"``)
=====================  ===============================================================

An agent with a memory (:mod:`training.agents.memory`) reads its memory's input: ``observation``
is then ``[batch, slots * k]``, the current observation first (``first_observation``: then
the episode's first; ``history``: then the previous ones, newest first, at an episode's
start copies of its first), which the flight code keeps between calls.

The normalization runs in float64, as ``VecNormalize`` computes it, then the network in
float32: ``Flatten, Cast(double), Sub(mean), Div(sqrt(var + eps)), Clip(+-clip_obs),
Cast(float)``, per layer ``MatMul, Add, activation``, then ``Clip`` (PPO) or ``Tanh``
and the rescaling ``low + 0.5 * (t + 1) * (high - low)`` (SAC, TD3) and a final clip
to the box, then the action map if the agent has one (``Mul(s)``; or ``Mul(a, a),
Mul(1 - s), Add(s), Mul(a)`` for the cubic) and a clip to [-1, 1], the compiled path's
float32 operations in its order; ``Reshape``.

``cmg-gym export SRC --trust --out DIR [--env-id ID --env-kwarg K=V ...]`` converts SB3's
own files (a ``cmg-gym train`` run, an RL Baselines3 Zoo run directory, any model or
checkpoint zip, a plain ``model.save()`` zip with its ``vecnormalize.pkl``) to the safe
format with :func:`training.agents.convert.convert` (it unpickles them, hence ``--trust``); the
env id and kwargs come from what the run records, and where nothing records them
``--env-id`` and ``--env-kwarg`` (at least the scenario) are required. Both can be given
at once (``--out`` and ``--onnx``).
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from cmg_gym.io import atomic_write, write_json
from training.agents.action_map import action_map_json
from training.agents.convert import add_conversion_arguments, conversion_env
from training.agents.inference import AgentPolicy, MlpActor, rounding_bound

OPSET = 17
INPUT_NAME = "observation"
OUTPUT_NAME = "action"
RESIDUAL_OUTPUT_NAME = "residual_action"
ONNX_FORMAT = "cmg-gym-agent-onnx"
CHECK_OBSERVATIONS = 10_000


def _require_deploy(module: str) -> Any:
    """Import ``module`` of the deploy extra, or a one-line ``ValueError`` saying so."""
    import importlib

    try:
        return importlib.import_module(module)
    except ModuleNotFoundError:
        raise ValueError(
            f"export --onnx: needs the 'deploy' extra: pip install 'cmg-gym[deploy]' "
            f"(missing module {module!r})"
        ) from None


def _activation_nodes(
    helper: Any, const: Callable[[str, float], str], name: str, x: str, out: str, tag: str
) -> list[Any]:
    """Nodes computing ``out = activation(x)`` as torch's default modules do; ``const``
    adds a float32 scalar initializer and returns its name."""
    simple = {"ReLU": "Relu", "Tanh": "Tanh", "Sigmoid": "Sigmoid", "Identity": "Identity"}
    if name in simple:
        return [helper.make_node(simple[name], [x], [out], name=f"{tag}_{name}")]
    if name == "ELU":
        return [helper.make_node("Elu", [x], [out], alpha=1.0, name=f"{tag}_elu")]
    if name == "LeakyReLU":
        return [helper.make_node("LeakyRelu", [x], [out], alpha=0.01, name=f"{tag}_leaky")]
    if name == "SiLU":
        return [
            helper.make_node("Sigmoid", [x], [f"{tag}_sig"], name=f"{tag}_sigmoid"),
            helper.make_node("Mul", [x, f"{tag}_sig"], [out], name=f"{tag}_silu"),
        ]
    if name == "GELU":  # exact (erf) GELU: 0.5 x (1 + erf(x / sqrt 2)); Gelu is opset 20
        return [
            helper.make_node("Mul", [x, const("c_inv_sqrt2", 1 / math.sqrt(2))], [f"{tag}_s"], name=f"{tag}_scale"),
            helper.make_node("Erf", [f"{tag}_s"], [f"{tag}_erf"], name=f"{tag}_erf"),
            helper.make_node("Add", [f"{tag}_erf", const("c_one", 1.0)], [f"{tag}_1p"], name=f"{tag}_1p"),
            helper.make_node("Mul", [x, f"{tag}_1p"], [f"{tag}_x1p"], name=f"{tag}_mul"),
            helper.make_node("Mul", [f"{tag}_x1p", const("c_half", 0.5)], [out], name=f"{tag}_gelu"),
        ]  # fmt: skip
    raise ValueError(f"export: activation {name!r} has no ONNX form here")


def onnx_model(policy: AgentPolicy) -> Any:
    """The ONNX graph (``onnx.ModelProto``, checked) of an agent's deterministic action:
    see the module docstring for its inputs, outputs and operations."""
    onnx = _require_deploy("onnx")
    from onnx import TensorProto, helper, numpy_helper

    actor: MlpActor = policy.actor
    spec, meta = actor.spec, policy.metadata
    init: list[Any] = []

    def const(name: str, value: Any, dtype: Any = np.float32) -> str:
        if all(t.name != name for t in init):
            init.append(numpy_helper.from_array(np.asarray(value, dtype=dtype), name))
        return name

    nodes = [helper.make_node("Flatten", [INPUT_NAME], ["flat"], axis=1, name="flatten")]
    x = "flat"
    if actor.normalization is not None:
        nodes += [
            helper.make_node("Cast", [x], ["obs64"], to=TensorProto.DOUBLE, name="to_double"),
            helper.make_node("Sub", ["obs64", const("obs_mean", actor.obs_shift, np.float64)], ["centered"], name="sub_mean"),
            helper.make_node("Div", ["centered", const("obs_std", actor.obs_scale, np.float64)], ["scaled"], name="div_std"),
            helper.make_node(
                "Clip",
                ["scaled", const("clip_lo", -actor.obs_clip, np.float64), const("clip_hi", actor.obs_clip, np.float64)],
                ["clipped"],
                name="clip_obs",
            ),
            helper.make_node("Cast", ["clipped"], ["normalized"], to=TensorProto.FLOAT, name="to_float"),
        ]  # fmt: skip
        x = "normalized"
    for k, layer in enumerate(spec.layers):
        tag = f"layer{k}"
        nodes += [
            helper.make_node("MatMul", [x, const(f"{tag}_weight", layer.weight)], [f"{tag}_mm"], name=f"{tag}_matmul"),
            helper.make_node("Add", [f"{tag}_mm", const(f"{tag}_bias", layer.bias)], [f"{tag}_pre"], name=f"{tag}_bias"),
        ]  # fmt: skip
        nodes += _activation_nodes(helper, const, layer.activation, f"{tag}_pre", f"{tag}_out", tag)
        x = f"{tag}_out"
    low, high = const("action_low", spec.low), const("action_high", spec.high)
    if spec.squash:
        if spec.mean_clip > 0:
            lo, hi = const("mean_lo", -spec.mean_clip), const("mean_hi", spec.mean_clip)
            nodes.append(helper.make_node("Clip", [x, lo, hi], ["mean_clipped"], name="clip_mean"))
            x = "mean_clipped"
        span = const("action_span", spec.high - spec.low)
        nodes += [
            helper.make_node("Tanh", [x], ["squashed"], name="tanh"),
            helper.make_node("Add", ["squashed", const("c_one", 1.0)], ["plus_one"], name="plus_one"),
            helper.make_node("Mul", [const("c_half", 0.5), "plus_one"], ["unit"], name="half"),
            helper.make_node("Mul", ["unit", span], ["spanned"], name="span"),
            helper.make_node("Add", [low, "spanned"], ["rescaled"], name="rescale"),
        ]  # fmt: skip
        x = "rescaled"
    output = RESIDUAL_OUTPUT_NAME if meta.residual is not None else OUTPUT_NAME
    act_shape = tuple(meta.action_space.shape)
    nodes += [
        helper.make_node("Max", [x, low], ["above_low"], name="clip_low"),
        helper.make_node("Min", ["above_low", high], ["in_box"], name="clip_high"),
    ]
    x = "in_box"
    amap = spec.action_map
    if not amap.is_identity:
        # MlpActor's float32 operations in its order (no fused multiply-add in either)
        s = const("map_scale", amap.scale32)
        if amap.kind == "linear":
            nodes.append(helper.make_node("Mul", [s, x], ["map_out"], name="map_linear"))
        else:
            nodes += [
                helper.make_node("Mul", [x, x], ["map_sq"], name="map_square"),
                helper.make_node("Mul", [const("map_cubic", amap.cubic32), "map_sq"], ["map_c_sq"], name="map_cubic"),
                helper.make_node("Add", [s, "map_c_sq"], ["map_slope"], name="map_slope"),
                helper.make_node("Mul", [x, "map_slope"], ["map_out"], name="map_apply"),
            ]  # fmt: skip
        lo, hi = const("map_lo", -1.0), const("c_one", 1.0)
        nodes += [
            helper.make_node("Max", ["map_out", lo], ["map_above"], name="map_clip_low"),
            helper.make_node("Min", ["map_above", hi], ["mapped"], name="map_clip_high"),
        ]
        x = "mapped"
    nodes.append(
        helper.make_node("Reshape", [x, const("action_shape", [-1, *act_shape], np.int64)], [output], name="reshape"),
    )  # fmt: skip
    graph = helper.make_graph(
        nodes,
        f"cmg_gym_{meta.algo}_actor",
        [helper.make_tensor_value_info(INPUT_NAME, TensorProto.FLOAT, ["batch", *meta.observation_space.shape])],
        [helper.make_tensor_value_info(output, TensorProto.FLOAT, ["batch", *act_shape])],
        initializer=init,
    )  # fmt: skip
    model = helper.make_model(
        graph,
        opset_imports=[helper.make_opsetid("", OPSET)],
        producer_name="cmg-gym",
        doc_string=(
            f"Deterministic action of a {meta.algo} agent trained in {meta.env_id}: raw "
            f"observation in, {output} out (normalization and action squashing included)."
        ),
    )
    props = {
        "format": ONNX_FORMAT,
        "algo": meta.algo,
        "env_id": str(meta.env_id),
        "env_kwargs": json.dumps(meta.env_kwargs, sort_keys=True),
        "residual": str(meta.residual),
        "residual_scale": str(meta.residual_scale),
        "num_timesteps": str(meta.num_timesteps),
        "memory": str(meta.memory),
    }
    if not amap.is_identity:  # an identity agent's graph stays what it was, to the byte
        props["action_map"] = json.dumps(action_map_json(amap), sort_keys=True)
    if meta.residual_projection != "none":
        props["residual_projection"] = meta.residual_projection
    helper.set_model_props(model, props)
    onnx.checker.check_model(model, full_check=True)
    return model


def check_observations(
    policy: AgentPolicy, n: int = CHECK_OBSERVATIONS, seed: int = 0
) -> np.ndarray:
    """``n`` observations uniform in the agent's observation box (where a bound is
    infinite: its normalization's mean +- 3 std, else standard normal), float32."""
    space = policy.metadata.observation_space
    rng = np.random.default_rng(seed)
    low, high = space.low.astype(np.float64), space.high.astype(np.float64)
    obs = rng.uniform(
        np.where(np.isfinite(low), low, 0.0),
        np.where(np.isfinite(high), high, 1.0),
        (n, *space.shape),
    )
    infinite = ~(np.isfinite(low) & np.isfinite(high))
    if infinite.any():
        norm = policy.normalization
        mean = norm.mean if norm is not None else np.zeros(space.shape)
        std = np.sqrt(norm.var) if norm is not None else np.ones(space.shape)
        normal = mean + 3 * std * rng.standard_normal((n, *space.shape))
        obs = np.where(infinite, normal, obs)
    return obs.astype(np.float32)


def check_onnx(path: str | Path, policy: AgentPolicy, obs: np.ndarray) -> float:
    """Run the graph at ``path`` with ONNX Runtime on ``obs`` and compare with ``policy``
    (the compiled path); the largest difference, or ``ValueError`` beyond float32 rounding
    (:func:`training.agents.inference.rounding_bound`)."""
    ort = _require_deploy("onnxruntime")
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    got = session.run(None, {INPUT_NAME: obs})[0]
    expected, _ = policy.predict(obs)
    n = len(obs)
    diff = np.abs(got.reshape(n, -1) - expected.reshape(n, -1))
    if np.any(diff > rounding_bound(policy.actor, obs.reshape(n, -1))):
        raise ValueError(
            f"export: {path}: ONNX Runtime's actions differ from the compiled path by up to "
            f"{diff.max():.3g}, beyond float32 rounding"
        )
    return float(diff.max())


def export_onnx(policy: AgentPolicy, path: str | Path) -> dict[str, Any]:
    """Write ``policy``'s ONNX graph to ``path`` (atomically) and check it with ONNX
    Runtime (:func:`check_onnx`); returns what was written and checked."""
    model = onnx_model(policy)
    target = atomic_write(path, lambda tmp: tmp.write_bytes(model.SerializeToString()))
    obs = check_observations(policy)
    diff = check_onnx(target, policy, obs)
    output = model.graph.output[0].name
    return {
        "onnx": str(target),
        "opset": OPSET,
        "input": INPUT_NAME,
        "output": output,
        "observation_shape": list(policy.metadata.observation_space.shape),
        "action_shape": list(policy.metadata.action_space.shape),
        "checked_observations": len(obs),
        "onnx_max_difference": diff,
    }


# -- the command ----------------------------------------------------------------------------


def run(args: argparse.Namespace) -> int:
    """The ``export`` subcommand."""
    from training.agents.format import AGENT_FILE
    from training.agents.inference import agent_policy
    from training.agents.loading import load_agent_files

    src = Path(args.src)
    if not src.exists():
        raise FileNotFoundError(f"export: no such file or directory {src}")
    safe = (src / AGENT_FILE).is_file() or src.name == AGENT_FILE
    if args.out is None and args.onnx is None:
        raise ValueError("export: nothing to write: give --onnx FILE and/or --out DIR")
    report: dict[str, Any] = {"source": str(src)}
    agent_dir = src.parent if src.name == AGENT_FILE else src
    if not safe:
        if args.out is None:
            raise ValueError(
                f"export: {src} is SB3's own format: convert it with --trust --out DIR first "
                "(--onnx can be given too)"
            )
        from training.agents.convert import convert

        env_id, env_kwargs = conversion_env(args)
        report["conversion"] = convert(
            src, args.out, trust=args.trust, env_id=env_id, env_kwargs=env_kwargs
        )
        agent_dir = Path(args.out)
        print(
            f"converted {report['conversion']['model']} ({report['conversion']['algo']}, "
            f"{report['conversion']['env_id']}) to {agent_dir}: actions equal SB3's on "
            f"{report['conversion']['checked_observations']} observations"
        )
    elif args.out is not None:
        raise ValueError(f"export: {src} is already in the safe format (no --out needed)")
    if args.onnx is not None:
        meta, state, norm = load_agent_files(agent_dir)
        policy = agent_policy(meta, state, norm, f"export: {agent_dir}")
        report["onnx"] = export_onnx(policy, args.onnx)
        o = report["onnx"]
        print(
            f"wrote {o['onnx']} (opset {o['opset']}): input {o['input']!r} float32 "
            f"[batch, {', '.join(map(str, o['observation_shape']))}], output {o['output']!r} "
            f"float32 [batch, {', '.join(map(str, o['action_shape']))}]; ONNX Runtime equals "
            f"the compiled path on {o['checked_observations']} observations "
            f"(max difference {o['onnx_max_difference']:.2g})"
        )
        if meta.memory is not None:
            print(
                f"note: an agent with the {meta.memory!r} memory: {INPUT_NAME!r} is its memory's "
                "input, the current observation first (training.agents.memory.Memory)"
            )
        if meta.residual is not None:
            print(
                f"note: a residual agent: {o['output']!r} is the correction; the action is "
                f"clip(a_{meta.residual} + {meta.residual_scale:g} * {o['output']}, -1, 1)"
            )
            if meta.residual_projection == "null":
                print(
                    f"note: {o['output']!r} is projected before it is added: onto the null "
                    "vector of the CMG Jacobian at the observed gimbal angles "
                    "(training.agents.residual.project)"
                )
    if args.json:
        print(f"wrote {write_json(args.json, report)}")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``cmg-gym export`` (a plugin of the ``cmg_gym.commands`` group)."""
    p = subparsers.add_parser(
        "export",
        help="an agent as an ONNX graph (--onnx), or SB3/RL Zoo files in the safe format (--out)",
        description=(
            "Write a trained agent's actor as an ONNX graph (normalization and action "
            "squashing inside; opset 17, input 'observation', output 'action'), checked "
            "with ONNX Runtime against the compiled path; and/or convert SB3's own files "
            "(a cmg-gym run, an RL Zoo run directory, a model zip) to the safe format, "
            "which needs --trust (they are unpickled)."
        ),
    )
    p.add_argument("src", metavar="AGENT_DIR_OR_SB3_FILES")
    p.add_argument("--onnx", default=None, metavar="FILE", help="write the ONNX graph here")
    p.add_argument("--out", default=None, metavar="DIR", help="write the safe format here")
    add_conversion_arguments(p)
    p.add_argument("--json", default=None, metavar="PATH", help="also write the report as JSON")
    p.set_defaults(func=run)

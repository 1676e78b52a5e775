"""The learned planner: a network from a slew to the plan of Eqs. (6)-(8), tracked by Eqs. (18)-(19).

The reference controller (:class:`baselines.reference.ReferencePolicy`) spends most of its
time planning each episode by SLSQP (Eq. 8). A plan is 8 numbers: the free parameters
``x`` of the degree-4 gimbal-rate polynomials of Eq. (6) left after the end conditions
(zero rates at both ends, Eq. 7, and the gimbals back at their start), in the optimizer's
scaled basis (:func:`baselines.open_loop.plan_parameters`). :class:`PlanModel` is a small
multilayer perceptron from :func:`baselines.plan_dataset.slew_features` (the start
attitude error as a rotation vector, the start gimbal angles as sin/cos) to ``x``, trained
on the plans of :mod:`baselines.plan_dataset` by ``training/learning/planner.py``. Its
forward pass here is numpy (no torch): the shipped agents' rule.

Since the basis spans only coefficients meeting the linear end conditions, every output
of the network is a plan with zero gimbal rates at ``t = 0`` and ``t = T`` and the gimbals
back at their start, by construction. The final attitude (Eq. 5, nonlinear) is met by a
few minimum-norm quasi-Newton steps of ``x`` (:func:`baselines.open_loop.plan_from_parameters`),
which move the plan as little as possible and do not look at ``m``.

Policies (``make_policy``):

* ``learned_plan``: :class:`LearnedPlanPolicy`, the model's plan met onto the target,
  tracked by the reference's own law (Eq. 18 torque, Eq. 19 null motion toward the plan's
  gimbal angles): only :meth:`ReferencePolicy.solve` is replaced;
* ``learned_plan_polished``: the network's plan as the start of at most 20 SLSQP iterations
  of the same problem on its own grid (:func:`baselines.open_loop.refine_plan`: the
  optimizer's phase 2 from that one start), met onto the target, then tracked.

The check. A plan is accepted only if

1. the network's own plan misses the target attitude by at most ``max_raw_residual``
   (0.1 rad) before it is met onto it: a wrong model's plan can be projected onto the
   target too, often with a fair min m (measured: 18 of 36 plans of 3 random-weight models
   on 12 held-out slews passed checks 2 and 3);
2. the met plan's final-attitude residual is at most ``max_residual`` (1e-6 rad);
3. its min m on the grid is at least ``min_measure`` (0.2, the re-planning reference's
   trigger).

A slew outside the model's domain (another degree, or a nonzero total momentum, which the
dataset never has: the capture scenarios) is not predicted at all; another maneuver time
or grid is refused when the policy is built. A rejected plan is never tracked silently:
with ``fallback="optimizer"`` (default) the episode is planned by the reference's optimizer
instead, a :class:`LearnedPlanWarning` names the slew and the reason, and
``model_fallbacks`` and ``events`` count it; with ``fallback="raise"`` a
:class:`LearnedPlanError` is raised.

Model file: ``NAME.json`` (metadata) beside ``NAME.safetensors`` (weights), shipped as
``baselines/data/learned_plan.{json,safetensors}``. The JSON holds ``format``,
``version``, ``inputs`` (the feature names, which must be
:data:`baselines.plan_dataset.INPUT_NAMES`), ``outputs`` (the parameter count),
``problem`` (duration, steps, degree the labels were solved for), ``architecture``
(layer sizes, activation), ``normalization`` (input and output mean and std),
``weights_sha256`` and ``training`` (dataset digest and size, epochs, losses, command).
The weights are ``layer{i}.weight`` ``(out, in)`` and ``layer{i}.bias`` ``(out,)``.
"""

from __future__ import annotations

import hashlib
import math
import os
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from safetensors.numpy import load as load_safetensors
from safetensors.numpy import save as save_safetensors

from baselines.open_loop import (
    OpenLoopProblem,
    OpenLoopSolution,
    plan_from_parameters,
    refine_plan,
)
from baselines.plan_dataset import INPUT_NAMES, slew_features
from baselines.reference import ReferencePolicy
from cmg_gym.config import SlewConfig

FORMAT = "cmg-gym learned plan"
FORMAT_VERSION = 1
MODEL_FILE = Path(__file__).parent / "data" / "learned_plan.json"
"""The shipped model's metadata (its weights beside it, ``.safetensors``)."""
ACTIVATIONS = ("tanh",)
MAX_RESIDUAL = 1e-6
"""Largest final-attitude residual (rad) of an accepted plan: 6e-5 deg."""
MAX_RAW_RESIDUAL = 0.1
"""Largest final-attitude residual (rad, 5.7 deg) of the network's plan before it is met
onto the target: a trained model's held-out plans miss by far less, random weights by more."""
MIN_MEASURE = 0.2
"""Smallest grid min m of an accepted plan (the re-planning reference's trigger)."""


class LearnedPlanError(Exception):
    """The model's plan failed the policy's check and ``fallback="raise"`` (not a
    ``RuntimeError``, which the reference's planning turns into a rest-at-target plan)."""


class LearnedPlanWarning(UserWarning):
    """The model's plan failed the policy's check; the optimizer planned instead."""


def _weights_path(path: Path) -> Path:
    return path.with_suffix(".safetensors")


@dataclass(frozen=True, eq=False)
class PlanModel:
    """A tanh multilayer perceptron from slew features to plan parameters, in numpy.

    ``weights``/``biases``: per layer ``(out, in)`` and ``(out,)``; ``input_mean``,
    ``input_std``, ``output_mean``, ``output_std``: the standardization the network was
    trained in; ``meta``: the model file's metadata (see the module docstring).
    """

    weights: list[np.ndarray]
    biases: list[np.ndarray]
    input_mean: np.ndarray
    input_std: np.ndarray
    output_mean: np.ndarray
    output_std: np.ndarray
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        sizes = [len(INPUT_NAMES)]
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            if w.ndim != 2 or w.shape[1] != sizes[-1] or b.shape != (w.shape[0],):
                raise ValueError(f"weights: layer {i} has shape {w.shape}, bias {b.shape}")
            if not (np.all(np.isfinite(w)) and np.all(np.isfinite(b))):
                raise ValueError(f"weights: layer {i} has non-finite values")
            sizes.append(w.shape[0])
        for name, size in (("input_mean", sizes[0]), ("input_std", sizes[0]),
                           ("output_mean", sizes[-1]), ("output_std", sizes[-1])):  # fmt: skip
            a = getattr(self, name)
            if a.shape != (size,) or not np.all(np.isfinite(a)):
                raise ValueError(f"{name}: expected {size} finite numbers, got shape {a.shape}")
        if np.any(self.input_std <= 0) or np.any(self.output_std <= 0):
            raise ValueError("normalization: standard deviations must be > 0")

    @property
    def layer_sizes(self) -> list[int]:
        """``[inputs, hidden..., outputs]``."""
        return [self.weights[0].shape[1]] + [w.shape[0] for w in self.weights]

    def predict(self, inputs: np.ndarray) -> np.ndarray:
        """Plan parameters ``(..., outputs)`` of slew features ``(..., 11)``."""
        a = (np.asarray(inputs, dtype=np.float64) - self.input_mean) / self.input_std
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            a = a @ w.T + b
            if i < last:
                a = np.tanh(a)
        return a * self.output_std + self.output_mean

    def save(self, path: str | os.PathLike[str], meta: dict[str, Any] | None = None) -> Path:
        """Write ``path`` (JSON, ``.json``) and its weights beside it (``.safetensors``)."""
        from cmg_gym.io import atomic_write, write_json

        path = Path(path)
        if path.suffix != ".json":
            raise ValueError(f"path: the model's metadata file must end in .json, got {path}")
        tensors = {}
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            tensors[f"layer{i}.weight"] = np.ascontiguousarray(w, dtype=np.float32)
            tensors[f"layer{i}.bias"] = np.ascontiguousarray(b, dtype=np.float32)
        blob = save_safetensors(tensors, metadata={"format": FORMAT})
        atomic_write(_weights_path(path), lambda tmp: tmp.write_bytes(blob))
        data = dict(meta if meta is not None else self.meta)
        data.update(
            format=FORMAT,
            version=FORMAT_VERSION,
            inputs=list(INPUT_NAMES),
            outputs=int(self.layer_sizes[-1]),
            architecture={"layers": self.layer_sizes, "activation": "tanh"},
            normalization={
                "input_mean": self.input_mean.tolist(),
                "input_std": self.input_std.tolist(),
                "output_mean": self.output_mean.tolist(),
                "output_std": self.output_std.tolist(),
            },
            weights_sha256=hashlib.sha256(blob).hexdigest(),
        )
        return write_json(path, data)

    @classmethod
    def load(cls, path: str | os.PathLike[str] = MODEL_FILE) -> PlanModel:
        """Read and check a model file; ``ValueError`` (one line naming the file) for a
        malformed or mismatched file, ``FileNotFoundError`` for a missing one."""
        from cmg_gym.io import read_json_object

        path = Path(path)
        meta = read_json_object(path, "model")
        weights_file = _weights_path(path)
        try:
            blob = weights_file.read_bytes()
        except FileNotFoundError:
            raise FileNotFoundError(f"model: {weights_file} not found") from None
        try:
            if meta.get("format") != FORMAT or meta.get("version") != FORMAT_VERSION:
                raise ValueError(f"not a '{FORMAT}' version {FORMAT_VERSION} file")
            if meta["inputs"] != list(INPUT_NAMES):
                raise ValueError(f"inputs {meta['inputs']} are not {list(INPUT_NAMES)}")
            if meta["architecture"]["activation"] not in ACTIVATIONS:
                raise ValueError(f"unknown activation {meta['architecture']['activation']!r}")
            if hashlib.sha256(blob).hexdigest() != meta["weights_sha256"]:
                raise ValueError(f"{weights_file.name} does not match weights_sha256")
            try:
                tensors = load_safetensors(blob)
            except Exception as exc:  # safetensors raises its own error types for bad bytes
                raise ValueError(
                    f"{weights_file.name} is not readable safetensors ({exc})"
                ) from None
            layers = len(meta["architecture"]["layers"]) - 1
            norm = meta["normalization"]
            model = cls(
                weights=[tensors[f"layer{i}.weight"].astype(np.float64) for i in range(layers)],
                biases=[tensors[f"layer{i}.bias"].astype(np.float64) for i in range(layers)],
                input_mean=np.array(norm["input_mean"], dtype=np.float64),
                input_std=np.array(norm["input_std"], dtype=np.float64),
                output_mean=np.array(norm["output_mean"], dtype=np.float64),
                output_std=np.array(norm["output_std"], dtype=np.float64),
                meta=meta,
            )
            if model.layer_sizes != meta["architecture"]["layers"]:
                raise ValueError(f"layers {model.layer_sizes} != {meta['architecture']['layers']}")
            problem = meta["problem"]
            for key in ("duration_s", "steps", "degree"):
                if key not in problem:
                    raise KeyError(f"problem.{key}")
        except (KeyError, TypeError, ValueError) as exc:
            detail = f"missing field {exc}" if isinstance(exc, KeyError) else str(exc)
            raise ValueError(f"model: {path} is a corrupted learned-plan model: {detail}") from None
        return model

    def random_like(self, seed: int = 0) -> PlanModel:
        """The same architecture and normalization with random weights (a wrong model, for
        checking that the policies catch it)."""
        rng = np.random.default_rng(seed)
        return PlanModel(
            weights=[rng.normal(scale=1.0 / math.sqrt(w.shape[1]), size=w.shape) for w in self.weights],
            biases=[rng.normal(scale=0.1, size=b.shape) for b in self.biases],
            input_mean=self.input_mean, input_std=self.input_std,
            output_mean=self.output_mean, output_std=self.output_std, meta=dict(self.meta),
        )  # fmt: skip


_shipped: PlanModel | None = None


def shipped_model() -> PlanModel:
    """The model shipped in ``baselines/data/`` (loaded once)."""
    global _shipped
    if _shipped is None:
        _shipped = PlanModel.load(MODEL_FILE)
    return _shipped


class LearnedPlanPolicy(ReferencePolicy):
    """The reference controller tracking the learned plan (module docstring).

    Arguments beyond :class:`ReferencePolicy`'s: ``model`` (default the shipped one),
    ``polish`` (``learned_plan_polished``: SLSQP from the model's plan), ``fallback``
    (``"optimizer"`` or ``"raise"``), ``max_raw_residual`` (rad, the network's plan before
    it is met onto the target), ``max_residual`` (rad) and ``min_measure`` of the check,
    ``polish_steps`` (quasi-Newton steps onto the target), ``polish_iterations`` (the
    polished policy's SLSQP iteration limit). ``plan_times`` holds each
    plan's wall time (s) and ``inference_times`` the network's alone; ``events`` one
    ``(slew description, reason)`` per rejected plan.
    """

    def __init__(
        self,
        *args: Any,
        model: PlanModel | None = None,
        polish: bool = False,
        fallback: str = "optimizer",
        max_residual: float = MAX_RESIDUAL,
        max_raw_residual: float = MAX_RAW_RESIDUAL,
        min_measure: float = MIN_MEASURE,
        polish_steps: int = 8,
        polish_iterations: int = 20,
        **kwargs: Any,
    ) -> None:
        super().__init__(*args, **kwargs)
        if fallback not in ("optimizer", "raise"):
            raise ValueError(f"fallback: must be 'optimizer' or 'raise', got {fallback!r}")
        if not max_residual > 0:
            raise ValueError(f"max_residual: must be > 0 rad, got {max_residual}")
        if not max_raw_residual > 0:
            raise ValueError(f"max_raw_residual: must be > 0 rad, got {max_raw_residual}")
        if not 0 <= min_measure < 1:
            raise ValueError(f"min_measure: must lie in [0, 1), got {min_measure}")
        self.model = shipped_model() if model is None else model
        trained = self.model.meta.get("problem", {})
        for name, value, key in (("maneuver_time", self.maneuver_time, "duration_s"),
                                 ("replan_steps", self.replan_steps, "steps")):  # fmt: skip
            if key in trained and trained[key] != value:
                raise ValueError(
                    f"{name}: the model was trained on plans with {key} = {trained[key]}, "
                    f"got {value}"
                )
        self.polish = bool(polish)
        self.fallback = fallback
        self.max_residual = float(max_residual)
        self.max_raw_residual = float(max_raw_residual)
        self.min_measure = float(min_measure)
        self.polish_steps = int(polish_steps)
        self.polish_iterations = int(polish_iterations)
        self.model_fallbacks = 0
        self.events: list[tuple[str, str]] = []
        self.plan_times: list[float] = []
        self.inference_times: list[float] = []

    @classmethod
    def for_config(  # type: ignore[override]
        cls, config: SlewConfig, polish: bool = False, **kwargs: Any
    ) -> LearnedPlanPolicy:
        """The policy for envs built with ``config``: every episode planned by the model,
        the paper's scenarios included (the reference tracks its shipped plan there)."""
        return cls(
            config.spacecraft, config.cluster, config.dt, config.horizon, solution=None,
            null_motion=True, polish=polish, **kwargs,
        )  # fmt: skip

    def _domain_error(self, problem: OpenLoopProblem) -> str | None:
        """Why the model cannot predict this problem's plan (None: it can)."""
        trained = self.model.meta.get("problem", {})
        if problem.degree != trained.get("degree", 4):
            return f"degree {problem.degree} (the model's: {trained.get('degree')})"
        if not problem.zero_momentum:
            return (
                f"total momentum {np.linalg.norm(problem.total_momentum):.3g} N m s (trained on 0)"
            )
        return None

    def learned_solution(self, problem: OpenLoopProblem) -> tuple[OpenLoopSolution, str | None]:
        """The model's plan of ``problem`` (polished if so built) and why the check rejects
        it (None: accepted). Raises nothing for a bad plan: the caller decides."""
        t0 = time.perf_counter()
        features = slew_features(problem.initial_attitude, problem.initial_gimbal_angles)
        x = self.model.predict(features)
        self.inference_times.append(time.perf_counter() - t0)
        if self.polish:
            sol = refine_plan(problem, x, maxiter=self.polish_iterations)
            raw = float(sol.diagnostics["start_attitude_residual"])
        else:
            sol = plan_from_parameters(problem, x, polish=self.polish_steps)
            raw = float(sol.diagnostics["attitude_residual_before"])
        self.plan_times.append(time.perf_counter() - t0)
        if not raw <= self.max_raw_residual:
            # the network's own plan misses the target by far: a wrong or out-of-domain
            # model, whose projection onto the target would be a plan it never learned
            return (
                sol,
                f"the network's plan misses the target by {raw:.3g} rad > {self.max_raw_residual:g}",
            )
        d = sol.diagnostics
        residual = float(d["attitude_residual"])
        if not residual <= self.max_residual:
            return sol, f"final-attitude residual {residual:.3g} rad > {self.max_residual:g}"
        m = float(d["grid_min_singularity_measure"])
        if not m >= self.min_measure:
            return sol, f"min m {m:.3g} < {self.min_measure:g}"
        return sol, None

    def solve(self, problem: OpenLoopProblem) -> OpenLoopSolution:
        """The learned plan if it passes the check, else the fallback (module docstring)."""
        from baselines.open_loop import describe

        reason = self._domain_error(problem)
        if reason is None:
            sol, reason = self.learned_solution(problem)
            if reason is None:
                return sol
        where = describe(problem)
        if self.fallback == "raise":
            raise LearnedPlanError(f"learned plan rejected for {where}: {reason}")
        self.model_fallbacks += 1
        self.events.append((where, reason))
        warnings.warn(
            f"learned plan rejected for {where}: {reason}; planned by the optimizer",
            LearnedPlanWarning,
            stacklevel=2,
        )
        return super().solve(problem)

"""The one registry of classical policy names.

Every command that takes a classical policy by name reads this table:
:func:`baselines.policies.make_policy`, ``cmg-gym evaluate --policy``, ``cmg-gym
compare`` and ``cmg-gym benchmark``. So a name one of them accepts the others accept,
and a name none knows is refused by all with the same reason
(:func:`unknown_policy_reason`).

Each :class:`PolicyEntry` says what the policy is (a one-line ``description``, the
benchmark's policy table), how it is built (``build``), what it needs beyond the env
config (``needs``) and which default line-ups it is in (``compare``, ``benchmark``).
``build(config, family, level, **kwargs)`` gets the :class:`baselines.families.Family`
and the level value when the policy acts on a family level (the benchmark's cells,
``cmg-gym evaluate --family F --level I``), ``None`` for both otherwise; most entries
ignore them, ``gsr_tuned`` takes that level's gains from them and the reference
controller its plan on the ``agile`` family.

Adding a policy is one :class:`PolicyEntry` in ``_BUILTIN`` (or a
:func:`register_policy` call from outside this module); it then runs by name
everywhere, and in the default line-ups of ``compare`` and ``benchmark`` unless its
entry says otherwise.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from baselines.policy import Policy
from cmg_gym.config import SlewConfig
from cmg_gym.params import Maneuver

if TYPE_CHECKING:  # families imports this module (its CLASSICAL line-up)
    from baselines.families import Family

Builder = Callable[..., Policy]
"""``build(config, family, level, **kwargs) -> Policy``."""


@dataclass(frozen=True)
class PolicyEntry:
    """One classical policy: its name, what it is, how it is built and what it needs."""

    name: str
    description: str
    """One line: what the policy is (shown in the benchmark's policy table)."""
    build: Builder
    """``build(config, family, level, **kwargs)``: the policy for the env ``config``;
    ``family`` and ``level`` (a level value of that family) are ``None`` outside a family."""
    needs: str = ""
    """What it takes beyond the env config, one line (empty: nothing)."""
    compare: bool = True
    """In ``cmg-gym compare``'s default line-up."""
    benchmark: bool = True
    """In ``cmg-gym benchmark``'s default line-up (:data:`baselines.families.CLASSICAL`)."""

    def __post_init__(self) -> None:
        if not (isinstance(self.name, str) and self.name.isidentifier()):
            raise ValueError(f"name: expected an identifier, got {self.name!r}")
        if (
            not isinstance(self.description, str)
            or not self.description
            or "\n" in self.description
        ):
            raise ValueError(f"description of {self.name!r}: expected one non-empty line")
        if not callable(self.build):
            raise ValueError(f"build of {self.name!r}: expected a callable")


# -- how each is built ---------------------------------------------------------------------------
# The builders import the policy classes when called: baselines.policies and
# baselines.families import this module, and the reference controller loads its plan.


def _regulator(law: str) -> Builder:
    def build(
        config: SlewConfig, family: Family | None, level: float | None, **kwargs: Any
    ) -> Policy:
        """:class:`baselines.policies.RegulatorPolicy` with this steering law."""
        from baselines.policies import RegulatorPolicy

        return RegulatorPolicy(config, law, **kwargs)

    return build


def _gsr_tuned(
    config: SlewConfig, family: Family | None, level: float | None, **kwargs: Any
) -> Policy:
    """The GSR regulator with a family level's gains (:func:`baselines.families.tuned_kwargs`),
    the paper's without a family; ``kwargs`` override them."""
    from baselines.families import tuned_kwargs
    from baselines.policies import RegulatorPolicy

    tuned = tuned_kwargs(family.name, level) if family is not None else {}
    return RegulatorPolicy(config, "gsr", **{**tuned, **kwargs})


def _pinv_fdi(
    config: SlewConfig, family: Family | None, level: float | None, **kwargs: Any
) -> Policy:
    """:class:`baselines.policies.FaultTolerantRegulator`."""
    from baselines.policies import FaultTolerantRegulator

    return FaultTolerantRegulator(config, **kwargs)


def _agile_plan(family: Family | None, level: float | None) -> dict[str, Any]:
    """On the agile family, the plan for its maneuver time (the shipped one is for 150 s)."""
    if family is None or family.name != "agile":
        return {}
    from baselines.families import agile_plan

    return {"solution": agile_plan(level)}


def _reference(null_motion: bool) -> Builder:
    def build(
        config: SlewConfig, family: Family | None, level: float | None, **kwargs: Any
    ) -> Policy:
        """``baselines.reference.ReferencePolicy.for_config``."""
        from baselines.reference import ReferencePolicy

        kwargs = {**_agile_plan(family, level), **kwargs}
        return ReferencePolicy.for_config(config, null_motion=null_motion, **kwargs)

    return build


def _reference_replan(
    config: SlewConfig, family: Family | None, level: float | None, **kwargs: Any
) -> Policy:
    """``baselines.reference.ReplanningReferencePolicy.for_config`` with null motion."""
    from baselines.reference import ReplanningReferencePolicy

    on_level = _agile_plan(family, level)
    if on_level:
        on_level["maneuver_time"] = level
    if family is not None and family.name == "sensing":
        # re-plan on tracking errors above what the attitude bias alone explains
        bias = config.sensing.attitude_bias_deg if config.sensing is not None else 0.0
        on_level["error_threshold_deg"] = max(0.5, 2.0 * bias)
    kwargs = {**on_level, **kwargs}
    return ReplanningReferencePolicy.for_config(config, null_motion=True, **kwargs)


# The paper's maneuver time, the default of Maneuver.duration (150 s).
_PAPER_MANEUVER_TIME = float(Maneuver.__dataclass_fields__["duration"].default)


def _min_time(
    config: SlewConfig, family: Family | None, level: float | None, **kwargs: Any
) -> Policy:
    """:class:`baselines.min_time_policy.MinTimePolicy` for the agile level's maneuver time
    (the paper's 150 s outside the agile family)."""
    from baselines.min_time_policy import MinTimePolicy

    on_agile = family is not None and family.name == "agile"
    maneuver_time = float(level) if on_agile else _PAPER_MANEUVER_TIME
    return MinTimePolicy.for_maneuver_time(config, maneuver_time, **kwargs)


def _learned_plan(polish: bool) -> Builder:
    def build(
        config: SlewConfig, family: Family | None, level: float | None, **kwargs: Any
    ) -> Policy:
        """``baselines.learned_plan.LearnedPlanPolicy.for_config`` (the shipped model)."""
        from baselines.learned_plan import LearnedPlanPolicy

        if family is not None and family.name == "agile" and level != _PAPER_MANEUVER_TIME:
            raise ValueError(
                f"level: the learned planner's model was trained on {_PAPER_MANEUVER_TIME:g} s "
                f"maneuvers; agile level {level:g} s is another maneuver time"
            )
        return LearnedPlanPolicy.for_config(config, polish=polish, **kwargs)

    return build


_AGILE_PLAN = "on an agile level, a plan (Eq. 8) for its maneuver time, made for the level"

_BUILTIN = (
    # The benchmark's order: the paper's controller, the regulator with each law, then the
    # tuned and the fault-tolerant regulators.
    PolicyEntry(
        "reference",
        "the paper's controller: its open-loop plan (Eq. 8) tracked by the Lyapunov "
        "law (Eq. 18) with null motion (Eq. 19)",
        _reference(True),
        needs=_AGILE_PLAN,
    ),
    PolicyEntry(
        "reference_replan",
        "the same, re-planning from the measured state when the tracking error or m "
        "crosses a threshold",
        _reference_replan,
        needs=_AGILE_PLAN + "; on a sensing level, a re-plan threshold above its attitude bias",
    ),
    PolicyEntry(
        "reference_no_null",
        "the paper's controller without null motion",
        _reference(False),
        needs=_AGILE_PLAN,
    ),
    PolicyEntry(
        "pinv",
        "Eq. (18) regulator (saturated body rate), Moore-Penrose pseudoinverse steering",
        _regulator("pinv"),
    ),
    PolicyEntry("sr", "Eq. (18) regulator, singularity-robust inverse", _regulator("sr")),
    PolicyEntry(
        "gsr", "Eq. (18) regulator, generalized singularity-robust inverse", _regulator("gsr")
    ),
    PolicyEntry(
        "gradient", "Eq. (18) regulator, local gradient null motion", _regulator("gradient")
    ),
    PolicyEntry("sda", "Eq. (18) regulator, singular direction avoidance", _regulator("sda")),
    PolicyEntry(
        "gsr_tuned",
        "Eq. (18) regulator with GSR and the gains tuned per family "
        "(`baselines.families.TUNED_GAINS`); without a family level, the paper's gains",
        _gsr_tuned,
        needs="a family level for its tuned gains (without one: the paper's gains, as `gsr`)",
        # Outside a family it is gsr: compare (one default env) would show gsr twice.
        compare=False,
    ),
    PolicyEntry(
        "pinv_fdi",
        "Eq. (18) regulator, pseudoinverse steering with stuck-gimbal detection and "
        "three-CMG steering after it",
        _pinv_fdi,
    ),
    PolicyEntry(
        "min_time",
        "Eq. (18) tracking law with Eq. (19) null motion about the max-margin plan that "
        "finishes the paper's slew in the maneuver time (baselines.min_time)",
        _min_time,
        needs="the paper's slew; on an agile level its maneuver time (else 150 s); plans "
        "other than the shipped agile ones need the 'optimal' extra (CasADi)",
        # Only the paper's slew: compare's yaw-offset and random scenarios are not its task.
        compare=False,
    ),
    PolicyEntry(
        "learned_plan",
        "the reference's tracking (Eqs. 18-19) of a plan predicted by a network from the "
        "episode's first state (baselines.learned_plan), the optimizer where its check fails",
        _learned_plan(False),
        needs="a 150 s maneuver from rest (the model's domain; elsewhere the optimizer plans, "
        "with a LearnedPlanWarning)",
    ),
    PolicyEntry(
        "learned_plan_polished",
        "the same, the network's plan polished by at most 20 SLSQP iterations of Eq. (8)",
        _learned_plan(True),
        needs="as learned_plan",
    ),
)

POLICIES: dict[str, PolicyEntry] = {}
"""Name -> entry, in registration order (the benchmark's report order)."""


def register_policy(entry: PolicyEntry) -> PolicyEntry:
    """Add ``entry`` to the registry; a name already taken is refused."""
    if not isinstance(entry, PolicyEntry):
        raise ValueError(f"entry: expected a PolicyEntry, got {type(entry).__name__}")
    if entry.name in POLICIES:
        raise ValueError(f"name: policy {entry.name!r} is already registered")
    POLICIES[entry.name] = entry
    return entry


for _entry in _BUILTIN:
    register_policy(_entry)


def policy_names(line_up: str | None = None) -> tuple[str, ...]:
    """The registered names in order; ``line_up`` ``"compare"`` or ``"benchmark"``: only
    those in that command's default line-up."""
    if line_up not in (None, "compare", "benchmark"):
        raise ValueError(f"line_up: expected None, 'compare' or 'benchmark', got {line_up!r}")
    return tuple(n for n, e in POLICIES.items() if line_up is None or getattr(e, line_up))


def unknown_policy_reason(name: Any) -> str:
    """Why ``name`` is refused, the same words from every command."""
    return f"{name!r} is not a classical policy (known: {', '.join(POLICIES)})"


def policy_entry(name: str) -> PolicyEntry:
    """The entry of ``name``; ``ValueError`` ("policy: ...") for a name not registered."""
    if not isinstance(name, str) or name not in POLICIES:
        raise ValueError(f"policy: {unknown_policy_reason(name)}")
    return POLICIES[name]


def family_level(
    family: str | Family | None, level: float | None
) -> tuple[Family | None, float | None]:
    """``(Family, level value)`` for a family name (or :class:`Family`) and a level value,
    ``(None, None)`` for neither; ``ValueError`` for an unknown family, a level without a
    family or a family without a level. A level need not be one of the family's listed
    levels (each family's env kwargs are a function of it), but it must be finite."""
    from baselines.families import FAMILIES, Family

    if family is None:
        if level is not None:
            raise ValueError(
                f"level: given without a family (a level is a difficulty of one of the "
                f"families: {', '.join(FAMILIES)})"
            )
        return None, None
    if isinstance(family, str):
        if family not in FAMILIES:
            raise ValueError(f"family: unknown {family!r}; known: {', '.join(FAMILIES)}")
        family = FAMILIES[family]
    elif not isinstance(family, Family):
        raise ValueError(f"family: expected a family name or Family, got {type(family).__name__}")
    if level is None:
        raise ValueError(
            f"level: family {family.name} needs a level ({family.parameter}: "
            f"{', '.join(f'{v:g}' for v in family.levels)})"
        )
    if isinstance(level, bool) or not isinstance(level, numbers.Real) or not math.isfinite(level):
        raise ValueError(f"level: expected a finite number, got {level!r}")
    return family, float(level)


def build_policy(
    name: str,
    config: SlewConfig,
    family: str | Family | None = None,
    level: float | None = None,
    **kwargs: Any,
) -> Policy:
    """The registered policy ``name`` for the env ``config``, on a family level when
    ``family`` and ``level`` (a value of that family's difficulty) are given; ``kwargs``
    go to its builder (they override what the family level sets)."""
    entry = policy_entry(name)
    if not isinstance(config, SlewConfig):
        raise ValueError(f"config: expected a SlewConfig, got {type(config).__name__}")
    fam, value = family_level(family, level)
    return entry.build(config, fam, value, **kwargs)

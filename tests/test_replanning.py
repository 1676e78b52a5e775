"""ReplanningReferencePolicy: the paper's controller re-planning Eq. (8) from the measured
state, run through the one evaluation loop (:func:`baselines.evaluation.evaluate`).

"Reaches the target" is the env's success: error <= 1 deg and |omega| <= 1e-3 rad/s at
the 200 s horizon. "Meets the singularity" is ``m < 0.05``, where the env is built to
terminate (``terminate_on_singularity``), so a run through it does not reach the target.
"""

from __future__ import annotations

import numpy as np
import pytest

from baselines.evaluation import EvaluationResult, evaluate, yaw_offset_options
from baselines.policy import Policy
from baselines.reference import ReferencePolicy, ReplanningReferencePolicy
from cmg_gym.config import SlewConfig
from cmg_gym.params import ASTREX_INERTIA, CMGCluster, Spacecraft

NOMINAL = SlewConfig(scenario="paper")
"""What every policy here is built from: the nominal model."""

TERMINATE = {"terminate_on_singularity": 0.05}


def _run(
    policy: Policy, yaw_deg: list[float], inertia_scale: float = 1.0, **env_kwargs: object
) -> EvaluationResult:
    """The paper's slew from these yaw offsets, on a spacecraft with ``inertia_scale``
    times the nominal inertia (the policy keeps the nominal model)."""
    kwargs = dict(env_kwargs)
    if inertia_scale != 1.0:
        kwargs["spacecraft"] = Spacecraft(inertia_scale * np.array(ASTREX_INERTIA))
    return evaluate(
        policy,
        "paper",
        len(yaw_deg),
        seed=0,
        env_kwargs=kwargs,
        options=yaw_offset_options(np.radians(yaw_deg)),
        progress=False,
        record=True,
    )


def _reaches_target(episode: dict) -> bool:
    return (
        not episode["terminated"]
        and episode["duration_s"] == pytest.approx(NOMINAL.horizon)
        and episode["final_error_deg"] <= 1.0
        and episode["final_body_rate"] <= 1e-3
    )


def test_without_a_trigger_it_commands_exactly_the_plain_reference() -> None:
    """On the paper's nominal slew the tracking error stays far below the threshold and
    m above it: no re-plan, and every commanded gimbal rate is bit-identical."""
    plain = _run(ReferencePolicy.for_config(NOMINAL), [0.0, 0.0])
    policy = ReplanningReferencePolicy.for_config(NOMINAL)
    replan = _run(policy, [0.0, 0.0])
    assert policy.events == [] and policy.replans == 0
    for a, b in zip(plain.trajectories, replan.trajectories, strict=True):
        np.testing.assert_array_equal(a["gimbal_rates"], b["gimbal_rates"])
        np.testing.assert_array_equal(a["quaternion"], b["quaternion"])
    assert replan.episodes == plain.episodes


def test_large_yaw_offsets_reach_the_target_clear_of_singularity() -> None:
    """Beyond about +-44 deg the plain reference, tracking the paper's plan, meets a
    saturation singularity; re-planned from the measured attitude at t = 0 the slew
    keeps m >= 0.5 and reaches the target."""
    yaw = [-60.0, 60.0]
    plain = _run(ReferencePolicy.for_config(NOMINAL), yaw, **TERMINATE)
    assert all(e["terminated"] and e["final_error_deg"] > 10.0 for e in plain.episodes)
    policy = ReplanningReferencePolicy.for_config(NOMINAL)
    replan = _run(policy, yaw, **TERMINATE)
    assert all(_reaches_target(e) for e in replan.episodes)
    assert min(e["min_singularity_measure"] for e in replan.episodes) >= 0.5
    assert [(i, t, why) for i, t, why, _ in policy.events] == [(0, 0.0, "error"), (1, 0.0, "error")]


def test_a_wrong_inertia_is_corrected_and_its_singularity_avoided() -> None:
    """The env's spacecraft has 1.5x the policy's inertia. From the paper's start the
    plain reference's soft gains leave 0.73 deg uncorrected at 200 s; re-planning near
    rest corrects it. From a 60 deg yaw offset the plain reference meets a singularity;
    the re-planning one reaches the target."""
    yaw = [0.0, 60.0]
    plain = _run(ReferencePolicy.for_config(NOMINAL), yaw, 1.5, **TERMINATE)
    policy = ReplanningReferencePolicy.for_config(NOMINAL)
    replan = _run(policy, yaw, 1.5, **TERMINATE)
    assert plain.episodes[0]["final_error_deg"] > 0.5
    assert plain.episodes[1]["terminated"] and not _reaches_target(plain.episodes[1])
    assert all(_reaches_target(e) for e in replan.episodes)
    assert replan.episodes[0]["final_error_deg"] < 0.2
    assert policy.replans >= 2 and policy.replan_failures == 0


def test_the_rate_mismatch_guard_keeps_a_wrong_model_from_running_away() -> None:
    """With 1.5x the inertia, re-planning from states the model cannot explain (its
    Eq. 5 rate 1.5x the observed one) re-plans every min_interval and ends far off."""
    free = ReplanningReferencePolicy.for_config(NOMINAL, max_rate_mismatch=None)
    guarded = ReplanningReferencePolicy.for_config(NOMINAL)
    runaway = _run(free, [0.0], 1.5).episodes[0]
    kept = _run(guarded, [0.0], 1.5).episodes[0]
    assert free.replans >= 10 and runaway["final_error_deg"] > 1.0
    assert guarded.replans <= 3 and kept["final_error_deg"] < 0.2
    # the guard lets re-plans through only near rest: after the planned 150 s, here
    assert all(t > 140.0 for _, t, _, _ in guarded.events)


def test_stiffer_gains_correct_a_large_inertia_error() -> None:
    """With 2x the inertia the paper's gains end more than 1 deg off; the stiffer gains
    the docstring recommends for an uncertain model reach the target to 0.01 deg."""
    soft = _run(ReplanningReferencePolicy.for_config(NOMINAL), [0.0], 2.0).episodes[0]
    stiff_policy = ReplanningReferencePolicy.for_config(NOMINAL, k=0.08, k1=0.4)
    stiff = _run(stiff_policy, [0.0], 2.0).episodes[0]
    assert soft["final_error_deg"] > 1.0
    assert stiff["final_error_deg"] < 0.01 and stiff["final_body_rate"] < 1e-4


def test_scheduled_replans_mid_maneuver_keep_tracking() -> None:
    """Re-planned every 30 s with the right model, mid-maneuver (nonzero body rate and
    gimbal angles, Eq. 5's momentum) the slew stays on target and clear of singularity."""
    policy = ReplanningReferencePolicy.for_config(NOMINAL, period=30.0)
    episode = _run(policy, [0.0]).episodes[0]
    assert [t for _, t, _, _ in policy.events] == [0.0, 30.0, 60.0, 90.0, 120.0, 150.0, 180.0]
    assert policy.replans == 7 and all(why == "period" for _, _, why, _ in policy.events)
    assert _reaches_target(episode) and episode["final_error_deg"] < 0.01
    assert episode["min_singularity_measure"] > 0.6


def test_batched_envs_replan_independently() -> None:
    """Two envs in one batch (one re-plans at t = 0, one never) act as each alone."""
    policy = ReplanningReferencePolicy.for_config(NOMINAL)
    both = _run(policy, [0.0, 60.0])
    assert policy.events == [(1, 0.0, "error", True)]
    for i, yaw in enumerate([0.0, 60.0]):
        alone_policy = ReplanningReferencePolicy.for_config(NOMINAL)
        alone = _run(alone_policy, [yaw])
        assert alone_policy.events == ([(0, 0.0, "error", True)] if i else [])
        np.testing.assert_allclose(
            both.trajectories[i]["gimbal_rates"],
            alone.trajectories[0]["gimbal_rates"],
            rtol=0,
            atol=1e-12,
        )
    # and took effect: the 60 deg env does not command what the plain reference does
    plain = _run(ReferencePolicy.for_config(NOMINAL), [60.0]).trajectories[0]["gimbal_rates"]
    assert np.max(np.abs(both.trajectories[1]["gimbal_rates"] - plain)) > 0.1


def test_bad_arguments_raise() -> None:
    args = (Spacecraft(), CMGCluster(), 0.5, 200.0)
    for kwargs, match in (
        ({"error_threshold_deg": 0.0}, "error_threshold_deg"),
        ({"measure_threshold": 1.5}, "measure_threshold"),
        ({"period": -1.0}, "period"),
        ({"min_interval": -1.0}, "min_interval"),
        ({"min_duration": 0.0}, "min_duration"),
        ({"max_rate_mismatch": 0.0}, "max_rate_mismatch"),
        ({"k": 0.0}, "gains"),
    ):
        with pytest.raises(ValueError, match=match):
            ReplanningReferencePolicy(*args, **kwargs)

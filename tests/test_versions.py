"""Registered env ids keep their behaviour: CMGSlew-v0 against digests recorded at commit
c8fd78c (tests/data/v0_digest.json), CMGSlew-v1 and CMGSteering-v0 (and v0 with task
features) against digests recorded at commit 90792fe (tests/data/env_digest.json).
Regenerate only for a deliberate new version; tests/v0_digest.py says what was re-recorded
once and why (the random scenario's CPU-dependent sampler, made portable)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests import v0_digest

DATA = Path(__file__).parent / "data"
RECORDED = json.loads((DATA / "v0_digest.json").read_text())
RECORDED_ENVS = json.loads((DATA / "env_digest.json").read_text())


@pytest.mark.parametrize("case", sorted(v0_digest.CASES))
def test_v0_trajectories_match_the_recorded_digest(case: str) -> None:
    kwargs = v0_digest.CASES[case]
    assert v0_digest.single_digest(kwargs) == RECORDED[f"single/{case}"]
    for mode in ("NextStep", "SameStep"):
        assert v0_digest.vector_digest(kwargs, mode) == RECORDED[f"vector_{mode}/{case}"]


@pytest.mark.parametrize(
    "env_id, case",
    [(env_id, case) for env_id, cases in v0_digest.ENV_CASES.items() for case in sorted(cases)],
)
def test_env_trajectories_match_the_recorded_digest(env_id: str, case: str) -> None:
    got = v0_digest.case_digests(env_id, case, v0_digest.ENV_CASES[env_id][case])
    assert got == {key: RECORDED_ENVS[key] for key in got}

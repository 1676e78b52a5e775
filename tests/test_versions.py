"""Registered env ids keep their behaviour: CMGSlew-v0 against digests recorded at commit
c8fd78c (tests/data/v0_digest.json, regenerate only for a deliberate new version)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests import v0_digest

RECORDED = json.loads((Path(__file__).parent / "data" / "v0_digest.json").read_text())


@pytest.mark.parametrize("case", sorted(v0_digest.CASES))
def test_v0_trajectories_match_the_recorded_digest(case: str) -> None:
    kwargs = v0_digest.CASES[case]
    assert v0_digest.single_digest(kwargs) == RECORDED[f"single/{case}"]
    for mode in ("NextStep", "SameStep"):
        assert v0_digest.vector_digest(kwargs, mode) == RECORDED[f"vector_{mode}/{case}"]

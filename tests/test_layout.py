"""The layout shows the architecture: imports point one way, between packages and inside
``training/``, and no two modules of ``training/`` import each other (lazy imports included)."""

from __future__ import annotations

import ast
import itertools
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
ORDER = ["cmg_gym", "baselines", "training"]
TRAINING_ORDER = ["agents", "learning", "evaluation"]


def _imports() -> dict[str, set[str]]:
    """Module name -> the project modules it imports (at any depth of its code)."""
    out: dict[str, set[str]] = {}
    for package in ORDER:
        for path in (ROOT / package).rglob("*.py"):
            name = ".".join(path.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")
            deps: set[str] = set()
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                    deps.add(node.module)
                elif isinstance(node, ast.Import):
                    deps |= {a.name for a in node.names}
            out[name] = {d for d in deps if d.split(".")[0] in ORDER}
    return out


def test_packages_import_one_way() -> None:
    wrong = [
        (m, d)
        for m, deps in _imports().items()
        for d in deps
        if ORDER.index(d.split(".")[0]) > ORDER.index(m.split(".")[0])
    ]
    assert not wrong, f"imports against cmg_gym <- baselines <- training: {wrong}"


def test_training_subpackages_import_one_way() -> None:
    def sub(module: str) -> str | None:
        parts = module.split(".")
        return (
            parts[1]
            if parts[0] == "training" and parts[1:2] and parts[1] in TRAINING_ORDER
            else None
        )

    wrong = []
    for m, deps in _imports().items():
        for d in deps:
            a, b = sub(m), sub(d)
            if a and b and TRAINING_ORDER.index(b) > TRAINING_ORDER.index(a):
                wrong.append((m, d))
    assert not wrong, f"imports against agents <- learning <- evaluation: {wrong}"


def test_no_two_modules_of_training_import_each_other() -> None:
    imports = {m: d for m, d in _imports().items() if m.startswith("training")}
    circles = [
        (a, b)
        for a, b in itertools.combinations(sorted(imports), 2)
        if b in imports[a] and a in imports[b]
    ]
    assert not circles, f"modules importing each other: {circles}"

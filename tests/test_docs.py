"""The documentation: every public module has an API page, README.md stays a front door
(at most 8,000 characters), and the code blocks of README.md and ``docs/*.md`` work.

How a fenced code block is treated (the marker is an HTML comment on the line just above
the fence, invisible on the rendered page):

* ``python`` blocks run, each in a fresh interpreter from an empty temporary directory,
  with this tree first on ``PYTHONPATH``, and must exit 0 within ``TIMEOUT_S``;
  ``<!-- test: skip (reason) -->`` skips one (the reason is required), for a block that
  needs an extra or a file the suite does not have.
* ``bash``/``sh`` blocks are checked, not run: each ``cmg-gym ...`` command line (with its
  ``\\`` continuations, without comments, pipes or ``&&`` tails) is parsed by the real
  parser, :func:`cmg_gym.cli.build_parser`, so a renamed command or flag, or a value of
  the wrong type, fails here. Lines that are not ``cmg-gym`` commands (``bash scripts/...``,
  ``python -m ...``, ``pip``, ``ray``) are not checked. A block marked
  ``<!-- test: run -->`` (fast ones only: seconds, no training) is also run line by
  line, ``cmg-gym`` as ``python -m cmg_gym.cli``, from an empty temporary directory.

The site's links, anchors and cross-references are checked by the strict build
(``scripts/docs.sh``, run by ``scripts/test.sh`` before the suite); README.md, which is
not part of the site, has its relative links checked here.
"""

from __future__ import annotations

import argparse
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
README_LIMIT = 8000
TIMEOUT_S = 180
# Packages whose modules each get an API page (a package's own page is its __init__).
API_PACKAGES = (
    "cmg_gym",
    "baselines",
    "training.agents",
    "training.learning",
    "training.evaluation",
)

FENCE = re.compile(
    r"(?:^<!-- test: (?P<marker>[^>]*?) -->\n)?^```(?P<lang>[a-z]*)\n(?P<body>.*?)^```$",
    re.MULTILINE | re.DOTALL,
)


def public_modules() -> list[str]:
    """Every public module of API_PACKAGES, found on disk (not through the docs)."""
    out = []
    for package in API_PACKAGES:
        out.append(package)
        folder = ROOT.joinpath(*package.split("."))
        out += [
            f"{package}.{p.stem}" for p in sorted(folder.glob("*.py")) if not p.stem.startswith("_")
        ]
    return out


def test_every_public_module_has_an_api_page() -> None:
    nav = (ROOT / "mkdocs.yml").read_text()
    lacking = []
    for module in public_modules():
        page = ROOT / "docs" / "api" / f"{module}.md"
        if not page.exists() or f"::: {module}\n" not in page.read_text():
            lacking.append(f"docs/api/{module}.md with the line '::: {module}'")
        if f"- api/{module}.md\n" not in nav:
            lacking.append(f"'- api/{module}.md' in the nav of mkdocs.yml")
    assert not lacking, "a public module without its API page: add " + "; ".join(lacking)


def test_no_api_page_for_a_module_that_is_gone() -> None:
    pages = {p.stem for p in (ROOT / "docs" / "api").glob("*.md")} - {"index"}
    stale = sorted(pages - set(public_modules()))
    assert not stale, f"API pages of modules that do not exist: {stale}"


def test_readme_is_a_front_door() -> None:
    size = len((ROOT / "README.md").read_text(encoding="utf-8"))
    assert size <= README_LIMIT, f"README.md has {size} characters (at most {README_LIMIT})"


def test_readme_links_exist() -> None:
    # README.md is not part of the site, so the strict build does not check its links.
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    targets = re.findall(r"\]\((?!https?://)([^)#\s]+)(?:#[^)]*)?\)", text)
    assert len(targets) >= 10, targets
    missing = sorted({t for t in targets if not (ROOT / t).exists()})
    assert not missing, f"README.md links to files that do not exist: {missing}"


def _blocks() -> list[tuple[str, str, str | None, str]]:
    """(where, language, marker, body) of every fenced block of README.md and docs/*.md."""
    out = []
    for path in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        text = path.read_text(encoding="utf-8")
        for match in FENCE.finditer(text):
            line = text.count("\n", 0, match.start("body"))
            where = f"{path.relative_to(ROOT)}:{line}"
            out.append((where, match["lang"], match["marker"], match["body"]))
    return out


BLOCKS = _blocks()
PYTHON = [b for b in BLOCKS if b[1] == "python"]
SHELL = [b for b in BLOCKS if b[1] in ("bash", "sh")]


def _env() -> dict[str, str]:
    env = dict(os.environ, PYTHONPATH=str(ROOT), MPLBACKEND="Agg")
    env.pop("DISPLAY", None)
    return env


def test_the_blocks_are_found() -> None:
    # The fence pattern must see the blocks (a pattern that matched nothing would pass all).
    assert len(PYTHON) >= 5 and len(SHELL) >= 10, (len(PYTHON), len(SHELL))
    markers = {b[2] for b in BLOCKS if b[2] is not None}
    unknown = {m for m in markers if m != "run" and not re.fullmatch(r"skip \(.+\)", m)}
    assert not unknown, f"markers other than 'run' and 'skip (reason)': {unknown}"


@pytest.mark.parametrize(("where", "lang", "marker", "body"), PYTHON, ids=[b[0] for b in PYTHON])
def test_python_block_runs(
    where: str, lang: str, marker: str | None, body: str, tmp_path: Path
) -> None:
    if marker is not None and marker.startswith("skip"):
        pytest.skip(marker)
    done = subprocess.run(
        [sys.executable, "-c", body], cwd=tmp_path, env=_env(), capture_output=True, text=True,
        timeout=TIMEOUT_S, check=False,
    )  # fmt: skip
    assert done.returncode == 0, f"{where}:\n{body}\n{done.stdout[-2000:]}{done.stderr[-3000:]}"


def command_lines(body: str) -> list[str]:
    """The shell lines of a block: continuations joined, comments and blank lines dropped."""
    lines, pending = [], ""
    for raw in body.splitlines():
        pending += raw
        if pending.endswith("\\"):
            pending = pending[:-1] + " "
            continue
        words = shlex.split(pending, comments=True)
        pending = ""
        if words:
            lines.append(shlex.join(words))
    return lines


def cmg_gym_args(line: str) -> list[str] | None:
    """The arguments of a ``cmg-gym`` command line (up to a pipe or ``&&``), else None."""
    words = shlex.split(line)
    if not words or words[0] != "cmg-gym":
        return None
    for stop in ("|", "&&", ";", ">"):
        if stop in words:
            words = words[: words.index(stop)]
    return words[1:]


@pytest.fixture(scope="module")
def parser() -> argparse.ArgumentParser:
    from cmg_gym.cli import build_parser

    return build_parser()


SHELL_COMMANDS = [
    (where, args)
    for where, _, _, body in SHELL
    for line in command_lines(body)
    if (args := cmg_gym_args(line)) is not None
]


def test_the_shell_blocks_hold_commands() -> None:
    assert len(SHELL_COMMANDS) >= 20, SHELL_COMMANDS


@pytest.mark.parametrize(("where", "args"), SHELL_COMMANDS, ids=[w for w, _ in SHELL_COMMANDS])
def test_command_line_parses(
    where: str, args: list[str], parser: argparse.ArgumentParser, capsys
) -> None:
    try:
        parser.parse_args(args)
    except SystemExit as exc:  # argparse's way of refusing a line (or --version's exit 0)
        error = capsys.readouterr().err.strip().splitlines()[-1:] or [""]
        assert exc.code == 0, f"{where}: cmg-gym {shlex.join(args)}: {error[0]}"


RUN = [b for b in SHELL if b[2] == "run"]


@pytest.mark.parametrize(("where", "lang", "marker", "body"), RUN, ids=[b[0] for b in RUN])
def test_fast_shell_block_runs(
    where: str, lang: str, marker: str, body: str, tmp_path: Path
) -> None:
    for line in command_lines(body):
        args = cmg_gym_args(line)
        assert args is not None, f"{where}: a run block holds cmg-gym commands only: {line}"
        done = subprocess.run(
            [sys.executable, "-m", "cmg_gym.cli", *args], cwd=tmp_path, env=_env(),
            capture_output=True, text=True, timeout=TIMEOUT_S, check=False,
        )  # fmt: skip
        assert done.returncode == 0, f"{where}: {line}\n{done.stdout[-2000:]}{done.stderr[-2000:]}"

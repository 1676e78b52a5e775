"""The ``cmg-gym`` command.

Subcommands are plugins registered under the entry-point group
``cmg_gym.commands`` (see pyproject.toml): each names a function
``register(subparsers)`` that adds its parser and sets ``func(args) -> int``.
So ``cmg_gym`` owns the command without importing ``baselines`` or ``training``,
and a subcommand whose optional extra is missing fails with a one-line hint.
"""

from __future__ import annotations

import argparse
import sys
from importlib.metadata import entry_points

from cmg_gym import __version__
from cmg_gym.io import write_json  # noqa: F401  (re-exported: cmg_gym.cli.write_json)

EXTRA_HINTS = {
    "stable_baselines3": "train",
    "torch": "train",
    "tensorboard": "train",
    "Basilisk": "validate",
    "rl_zoo3": "zoo",
    "optuna": "train",
    "safetensors": "train",
    "casadi": "optimal",
}


def missing_extra_hint(exc: ModuleNotFoundError) -> str | None:
    """A one-line install hint when ``exc`` is a missing optional dependency."""
    root = (exc.name or "").split(".")[0]
    extra = EXTRA_HINTS.get(root)
    if extra is None:
        return None
    return (
        f"this needs the '{extra}' extra: pip install 'cmg-gym[{extra}]' (missing module {root!r})"
    )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="cmg-gym",
        description="CMG spacecraft steering: env benchmarks, the paper's controller, RL agents.",
    )
    parser.add_argument("--version", action="version", version=f"cmg-gym {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for ep in sorted(entry_points(group="cmg_gym.commands"), key=lambda e: e.name):
        try:
            register = ep.load()
        except ModuleNotFoundError as exc:
            hint = missing_extra_hint(exc) or f"cannot load: {exc}"
            p = sub.add_parser(ep.name, help=f"(unavailable: {hint})")
            p.set_defaults(func=lambda args, h=hint: _fail(h))
            continue
        register(sub)
    return parser


def _fail(message: str) -> int:
    print(f"cmg-gym: {message}", file=sys.stderr)
    return 2


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except ModuleNotFoundError as exc:
        hint = missing_extra_hint(exc)
        if hint is None:
            raise
        return _fail(hint)
    except (ValueError, FileNotFoundError) as exc:
        return _fail(str(exc))
    except KeyboardInterrupt:
        return _fail("interrupted")


if __name__ == "__main__":
    sys.exit(main())

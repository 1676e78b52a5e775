"""Files the project writes: JSON results and atomic replacement.

Every result file (CLI ``--json`` output, run metadata, reports, model files) is
written through :func:`atomic_write`: into a temporary file beside the target, then
renamed over it, so an interrupted write (a kill, a full disk) never leaves a
truncated file where an earlier result was. :func:`write_json` is that for JSON,
with numpy values converted and non-finite floats written as ``null``.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np


def jsonable(value: Any) -> Any:
    """``value`` with numpy arrays and scalars as plain Python, tuples as lists, dict keys
    as strings and non-finite floats as ``None`` (JSON has no NaN)."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, np.generic):
        return jsonable(value.item())
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _umask_mode() -> int:
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


def atomic_write(path: str | os.PathLike[str], write: Callable[[Path], None]) -> Path:
    """Call ``write(tmp)`` to fill a temporary file beside ``path``, then rename it to
    ``path``; on any error the temporary file is removed and ``path`` is untouched.

    ``write`` gets the temporary file's path (it exists, empty) and may write it by
    name, as SB3's ``save`` methods do. The result gets the usual umask-based mode
    (``mkstemp`` would leave it 0600). Parent directories are created.
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    # Keep the suffix: some writers (SB3's save) append ".zip" to names without it.
    fd, tmp_name = tempfile.mkstemp(
        dir=target.parent, prefix=f".{target.name}.", suffix=f".tmp{target.suffix}"
    )
    tmp = Path(tmp_name)
    try:
        os.fchmod(fd, _umask_mode())
        os.close(fd)
        write(tmp)
        os.replace(tmp, target)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return target


def write_text(path: str | os.PathLike[str], text: str) -> Path:
    """Write ``text`` to ``path`` atomically."""
    return atomic_write(path, lambda tmp: tmp.write_text(text))


def write_json(path: str | os.PathLike[str], data: Any) -> Path:
    """Write ``data`` as indented JSON atomically (see :func:`jsonable`); returns the path."""
    text = json.dumps(jsonable(data), indent=2, allow_nan=False) + "\n"
    return write_text(path, text)


def read_json_object(path: str | os.PathLike[str], what: str) -> dict[str, Any]:
    """A JSON file holding an object, as a dict; ``ValueError`` naming the file (prefixed
    by ``what``, e.g. ``"policy"``) if it is not valid JSON or not an object.
    ``FileNotFoundError`` if it is missing."""
    p = Path(path)
    try:
        value = json.loads(p.read_bytes())
    except FileNotFoundError:
        raise FileNotFoundError(f"{what}: {p} not found") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{what}: {p} is not valid JSON: {exc}") from None
    if not isinstance(value, dict):
        raise ValueError(f"{what}: {p} must hold a JSON object, got {type(value).__name__}")
    return value

"""Turn the Sphinx roles of the docstrings into autorefs cross-references.

The docstrings of cmg-gym are Markdown (headings, tables) with the Sphinx roles
``:func:``, ``:class:``, ``:mod:``, ``:data:``, ``:meth:`` and ``:attr:`` for the names
they mention, e.g. ``:func:`~baselines.evaluation.evaluate```. mkdocstrings renders
Markdown as written but leaves the roles as text. This griffe extension rewrites each
role as an autorefs reference, ``[`evaluate`][baselines.evaluation.evaluate]``, after the
package is loaded, so the name becomes a link to its API page and a name that does not
resolve fails ``mkdocs build --strict``.

It is written here rather than taken from a plugin because the published ones either
convert whole RST docstrings (which would mangle the Markdown tables) or resolve only
fully qualified names; the docstrings also use short names (``:func:`step```) that
mean a name in scope of the object documented, which griffe's ``Object.resolve``
answers. Names outside this project (numpy, gymnasium, SB3) render as code, unlinked.

Some names exist only when the code runs, which griffe's static analysis cannot see:
constants bound by tuple unpacking (``P_DT, P_MAX_RATE = 0, 1``), a module's lazy
``__getattr__`` names, attributes set in ``__post_init__``. A reference to such a name
links to the object that defines it (its module or class), provided the name occurs in
that object's code; a name that occurs nowhere is still emitted as a reference and fails
the build.
"""

from __future__ import annotations

import ast
import re
from functools import cache
from typing import Any

import griffe

# The packages whose objects have API pages (a reference into one of them must resolve).
OWN = ("cmg_gym", "baselines", "training")

ROLE = re.compile(r":(?:func|class|mod|data|meth|attr|obj):`(~?)([\w.]+)(\(\))?`")


def _in_scope(obj: griffe.Object, name: str) -> str | None:
    """The full path of ``name`` as written in ``obj``'s docstring, or None."""
    head, _, rest = name.partition(".")
    scope: griffe.Object | None = obj
    while scope is not None:
        try:
            found = scope.resolve(head)
        except (griffe.NameResolutionError, AttributeError):
            scope = scope.parent
            continue
        return f"{found}.{rest}" if rest else found
    return None


@cache
def _names_in_code(source: str) -> frozenset[str]:
    """Every identifier that ``source`` binds, reads or spells as a string, docstrings
    (bare string statements) left out."""
    tree = ast.parse(source)
    docstrings = {
        id(node.value)
        for node in ast.walk(tree)
        if isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant)
    }
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Name):
            names.add(node.id)
        elif isinstance(node, ast.Attribute):
            names.add(node.attr)
        elif isinstance(node, ast.Constant) and isinstance(node.value, str):
            if id(node) not in docstrings:
                names.add(node.value)
    return frozenset(names)


def _canonical(path: str, collection: griffe.ModulesCollection) -> str:
    """The path where an API page renders ``path``: aliases (``training.agents.load_policy``
    re-exported from ``loading``) followed to the object's own path; a name only the
    running code defines replaced by the module or class that defines it."""
    parent, _, name = path.rpartition(".")
    try:
        target = collection.get_member(path)
    except (KeyError, ValueError, griffe.AliasResolutionError):
        try:
            owner = collection.get_member(parent)
        except (KeyError, ValueError, griffe.AliasResolutionError):
            return path
        if owner.is_alias or owner.kind.value not in ("module", "class"):
            return path
        source = owner.filepath.read_text() if owner.is_module else owner.source
        return _canonical(parent, collection) if name in _names_in_code(source) else path
    try:
        return target.canonical_path if target.is_alias else target.path
    except griffe.AliasResolutionError:
        return path


def _defined_in_code(
    obj: griffe.Object, name: str, collection: griffe.ModulesCollection
) -> str | None:
    """For a short name griffe does not know: the documented object whose code defines it
    (the nearest enclosing class or module), or None."""
    scope: griffe.Object | None = obj
    while scope is not None:
        candidate = f"{scope.path}.{name}"
        if _canonical(candidate, collection) != candidate:
            return candidate
        scope = scope.parent
    return None


def _rewrite(obj: griffe.Object, text: str, collection: griffe.ModulesCollection) -> str:
    def link(match: re.Match[str]) -> str:
        short, name, call = match.group(1), match.group(2), match.group(3) or ""
        shown = (name.rsplit(".", 1)[-1] if short else name) + call
        if name.split(".", 1)[0] in OWN:
            path = name
        else:
            path = _in_scope(obj, name) or _defined_in_code(obj, name, collection)
            if path is None:
                # Unresolved: emit the reference anyway, so the strict build names it.
                return f"[`{shown}`][{name}]"
        if path.split(".", 1)[0] not in OWN:
            return f"`{shown}`"
        return f"[`{shown}`][{_canonical(path, collection)}]"

    return ROLE.sub(link, text)


class SphinxRoles(griffe.Extension):
    """Rewrite the roles of every docstring of a package once it is fully loaded."""

    def on_package(self, *, pkg: griffe.Module, loader: griffe.GriffeLoader, **kwargs: Any) -> None:
        seen: set[int] = set()

        def visit(obj: griffe.Object) -> None:
            if id(obj) in seen:
                return
            seen.add(id(obj))
            if obj.docstring is not None:
                obj.docstring.value = _rewrite(obj, obj.docstring.value, loader.modules_collection)
            for member in obj.members.values():
                if not member.is_alias:
                    visit(member)

        visit(pkg)

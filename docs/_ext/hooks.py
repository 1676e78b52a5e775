"""MkDocs hooks of the cmg-gym site.

BENCHMARK.md and REPORT.md, the reports ``cmg-gym benchmark`` and ``cmg-gym compare``
write at the repository root, link their figures and JSON as ``docs/figures/...`` so
that the links work on GitHub. The site shows them as pages of ``docs/``, where those
links must be relative to ``docs/``. pymdownx.snippets (which includes CHANGELOG.md and
CONTRIBUTING.md) cannot rewrite links, so this hook expands the include line of these
two files itself, with the prefix stripped; the strict build then still checks that every
figure they show exists.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]
REPORTS = ("BENCHMARK.md", "REPORT.md")
INCLUDE = re.compile(r'^--8<-- "(' + "|".join(map(re.escape, REPORTS)) + r')"$', re.MULTILINE)


def on_page_markdown(markdown: str, page: Any, **kwargs: Any) -> str:
    if "/" in page.file.src_uri:  # the rewritten links are relative to docs/ itself
        return markdown

    def expand(match: re.Match[str]) -> str:
        text = (ROOT / match.group(1)).read_text(encoding="utf-8")
        return re.sub(r"\]\(docs/", "](", text)

    return INCLUDE.sub(expand, markdown)

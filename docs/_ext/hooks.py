"""MkDocs hooks of the cmg-gym site.

BENCHMARK.md and REPORT.md, the reports ``cmg-gym benchmark`` and ``cmg-gym compare``
write at the repository root, link their figures and JSON as ``docs/figures/...`` so
that the links work on GitHub. The site shows them as pages of ``docs/``, where those
links must be relative to ``docs/``. pymdownx.snippets (which includes CHANGELOG.md and
CONTRIBUTING.md) cannot rewrite links, so this hook expands the include line of these
two files itself, with the prefix stripped; the strict build then still checks that every
figure they show exists.

Each env page opens, as Gymnasium's env pages do, with a table of its spaces and how to
make it. The hook builds that table from the registered env itself (the line
``<!-- env-summary ENV_ID -->``), so it cannot drift from the code either.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]
REPORTS = ("BENCHMARK.md", "REPORT.md")
ENV_SUMMARY = re.compile(r"^<!-- env-summary (?P<env_id>[\w-]+) -->$", re.MULTILINE)
INCLUDE = re.compile(r'^--8<-- "(' + "|".join(map(re.escape, REPORTS)) + r')"$', re.MULTILINE)


def _env_summary(match: re.Match[str]) -> str:
    import gymnasium as gym

    import cmg_gym  # noqa: F401  (registers every env id)

    env_id = match["env_id"]
    env = gym.make(env_id)
    cls = type(env.unwrapped)
    path = f"{cls.__module__}.{cls.__qualname__}"
    obs = env.observation_space
    env.close()
    return "\n".join(
        [
            "| | |",
            "|---|---|",
            f"| Action Space | `{env.action_space}` |",
            f"| Observation Space | `Box(low, high, {obs.shape}, {obs.dtype})` |",
            f'| import | `import cmg_gym`, then `gymnasium.make("{env_id}")` |',
            f'| batched | `gymnasium.make_vec("{env_id}", num_envs=N)` |',
            f"| class | [`{path}`][{path}] |",
        ]
    )


def on_page_markdown(markdown: str, page: Any, **kwargs: Any) -> str:
    markdown = ENV_SUMMARY.sub(_env_summary, markdown)
    if "/" in page.file.src_uri:  # the rewritten links are relative to docs/ itself
        return markdown

    def expand(match: re.Match[str]) -> str:
        text = (ROOT / match.group(1)).read_text(encoding="utf-8")
        return re.sub(r"\]\(docs/", "](", text)

    return INCLUDE.sub(expand, markdown)

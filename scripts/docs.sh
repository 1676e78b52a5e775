#!/usr/bin/env bash
# Build the documentation site into site/ with warnings as errors (broken links and
# anchors, unresolved cross-references, missing includes and API pages fail the build).
# mkdocstrings imports the code of this tree (mkdocs.yml: paths [.]).
set -euo pipefail
cd "$(dirname "$0")/.."
NO_MKDOCS_2_WARNING=1 PYTHONPATH=. .venv/bin/mkdocs build --strict --site-dir site "$@"

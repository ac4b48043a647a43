#!/usr/bin/env bash
# Quickstart, part 2: set up, then lint (ruff), type-check (mypy) and run every test (pytest).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/ruff check .
.venv/bin/ruff format --check .
.venv/bin/mypy
exec .venv/bin/python -m pytest -q "$@"

#!/usr/bin/env bash
# Quickstart, part 1: set up, then run the pipeline on a synthetic recording made on the spot.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
exec .venv/bin/egonav-demo "$@"

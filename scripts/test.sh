#!/usr/bin/env bash
# The tests: set up (idempotent), lint, then the whole suite (simulator tests render on the CPU for real).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/python -m ruff check egr_ms tests scripts
exec .venv/bin/python -m pytest -q "$@"

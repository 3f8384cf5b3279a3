#!/usr/bin/env bash
# The main job: set up (idempotent), then run the pipeline's quick CPU profile. Outputs go to results/.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
exec .venv/bin/python -m egr_ms.pipeline "$@"

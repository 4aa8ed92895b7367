#!/usr/bin/env bash
# The test command: set up (if needed), then run the whole test suite.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$ROOT/scripts/setup.sh"
cd "$ROOT"
# one BLAS thread per process (tests/conftest.py, brain_motion_node/cli.py say why)
export OPENBLAS_NUM_THREADS="${OPENBLAS_NUM_THREADS:-1}"
exec .venv/bin/python -m pytest tests "$@"

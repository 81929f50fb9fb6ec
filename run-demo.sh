#!/usr/bin/env bash
# Run the demo: ./run-demo.sh [arguments of `dynmanip demo`...]
# Sets up .venv first if needed (tools/ensure-venv.sh).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")"
source tools/ensure-venv.sh
ensure_venv
exec dynmanip demo "$@"

#!/usr/bin/env bash
# Run the test suite: ./run-tests.sh [pytest arguments...]
# Sets up .venv first if needed (tools/ensure-venv.sh).  Exits non-zero on any failure, and also
# when pytest collected no test (its exit code 5).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")"
source tools/ensure-venv.sh
ensure_venv

set +e
python -m pytest "$@"
rc=$?
set -e
if [ "${rc}" -eq 5 ]; then
    echo "run-tests.sh: pytest ran no test; counting that as a failure" >&2
    exit 1
fi
exit "${rc}"

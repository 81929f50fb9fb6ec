# shellcheck shell=bash
# Sourced by ./run-tests.sh and ./run-demo.sh: make sure .venv exists and holds everything that
# requirements-dev.txt names (the ROS 2 wheels, this package in editable mode with its runtime
# and test dependencies), then put .venv/bin first on PATH.
#
# The install is skipped when .venv/.dynmanip-stamp matches a hash of the files that define it;
# `rm .venv/.dynmanip-stamp` forces a reinstall, `rm -rf .venv` a fresh environment.
# Override the interpreter with DYNMANIP_PYTHON (default python3.11).

dynmanip_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
dynmanip_venv="${dynmanip_root}/.venv"

dynmanip_stamp() {
    # Hash of everything that decides what gets installed, plus the interpreter's version.
    (
        cd "${dynmanip_root}"
        cat requirements-ros.txt requirements-dev.txt setup.py setup.cfg tools/ensure-venv.sh
        "${dynmanip_venv}/bin/python" -c 'import sys; print(sys.version)'
    ) | sha256sum | cut -d' ' -f1
}

ensure_venv() {
    local python="${DYNMANIP_PYTHON:-python3.11}"
    # Serialise set-up between scripts started at the same time (lock the repo directory).
    exec 9<"${dynmanip_root}"
    if command -v flock >/dev/null 2>&1; then
        flock 9
    fi

    if ! "${dynmanip_venv}/bin/python" -c \
            'import sys; sys.exit(sys.version_info[:2] != (3, 11))' >/dev/null 2>&1; then
        if ! command -v "${python}" >/dev/null 2>&1; then
            echo "dynmanip: ${python} not found; install Python 3.11 or set DYNMANIP_PYTHON" >&2
            return 1
        fi
        if [ -e "${dynmanip_venv}" ]; then
            echo "dynmanip: ${dynmanip_venv} is not a working Python 3.11 venv; recreating it" >&2
            rm -rf "${dynmanip_venv}"
        fi
        echo "dynmanip: creating ${dynmanip_venv}" >&2
        "${python}" -m venv "${dynmanip_venv}"
    fi

    local stamp
    stamp="$(dynmanip_stamp)"
    if [ "$(cat "${dynmanip_venv}/.dynmanip-stamp" 2>/dev/null || true)" != "${stamp}" ]; then
        echo "dynmanip: installing requirements-dev.txt into .venv (the first time takes a few minutes)" >&2
        (
            cd "${dynmanip_root}"
            "${dynmanip_venv}/bin/python" -m pip install --quiet --quiet --disable-pip-version-check \
                -r requirements-dev.txt
        )
        # numba compiles the planner's kernels once and caches them in dynmanip_core's
        # __pycache__: do it here, not in the first plan (a source change recompiles the
        # kernels it touches at their first use)
        echo "dynmanip: compiling the planner's kernels (numba, once per install: about 80 s)" >&2
        "${dynmanip_venv}/bin/python" -c 'from dynmanip_core.planner import warm_up; warm_up()
from dynmanip_core.slsqp import warm_up_numba; warm_up_numba()'
        echo "${stamp}" >"${dynmanip_venv}/.dynmanip-stamp"
    fi

    if command -v flock >/dev/null 2>&1; then
        flock -u 9
    fi
    exec 9<&-

    export VIRTUAL_ENV="${dynmanip_venv}"
    export PATH="${dynmanip_venv}/bin:${PATH}"
}

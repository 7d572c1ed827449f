#!/usr/bin/env bash
# The Python front end (python/): a project-local virtual environment (.venv, git-ignored)
# with pinned maturin, numpy, gymnasium and pytest from PyPI (wheels cached in
# .deps/cache/pip), the extension built into it with `maturin develop --release` (it
# reuses the workspace's target/), then its tests with pytest. Called by scripts/test.sh;
# `bash scripts/python.sh --no-test` only builds.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="$ROOT/.venv"
export PIP_CACHE_DIR="$ROOT/.deps/cache/pip"
if [ ! -x "$VENV/bin/python" ]; then
    python3 -m venv "$VENV"
fi
REQS=(maturin==1.16.0 numpy==2.4.6 gymnasium==1.4.0 pytest==9.2.0)
if ! "$VENV/bin/python" -m pip show -q maturin numpy gymnasium pytest >/dev/null 2>&1; then
    "$VENV/bin/python" -m pip install -q --disable-pip-version-check "${REQS[@]}"
fi
LOG="$ROOT/target/maturin-develop.log"
mkdir -p "$ROOT/target"
if ! (cd "$ROOT/python" && VIRTUAL_ENV="$VENV" PATH="$VENV/bin:$PATH" maturin develop --release --locked >"$LOG" 2>&1); then
    cat "$LOG" >&2
    echo "error: building the Python package failed (log above, also in $LOG)" >&2
    exit 1
fi
"$VENV/bin/python" -c "import mjdrive"
if [ "${1:-}" != "--no-test" ]; then
    cd "$ROOT"
    "$VENV/bin/python" -m pytest python/tests -q
fi

# Sourced by ./run and ./test: make .venv and install the project into it when needed, and
# the dashboard's npm packages (uPlot) into frontend/node_modules.
# Each step reruns only when its input changed since the last time (stamp files).
set -euo pipefail
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  echo "setting up .venv (first run only)..." >&2
  "$PY" -m venv .venv
fi
want="$1"   # "." or ".[dev]"
stamp=".venv/.installed-$(sha1sum pyproject.toml | cut -c1-12)-${want//[^a-z]/}"
if [ ! -f "$stamp" ]; then
  .venv/bin/python -m pip install --quiet --upgrade pip >&2
  .venv/bin/python -m pip install --quiet -e "$want" >&2
  touch "$stamp"
fi
if [ -f frontend/package-lock.json ]; then
  npm_stamp="frontend/node_modules/.installed-$(sha1sum frontend/package-lock.json | cut -c1-12)"
  if [ ! -f "$npm_stamp" ]; then
    if ! command -v npm >/dev/null; then
      echo "npm not found: the dashboard needs Node.js and npm for uPlot (apt-get install npm)" >&2
      exit 1
    fi
    echo "installing the dashboard's npm packages..." >&2
    (cd frontend && npm ci --no-audit --no-fund --loglevel=error >&2)
    touch "$npm_stamp"
  fi
fi

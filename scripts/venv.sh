# Sourced by ./run and ./test: make .venv and install the project into it when needed.
# Reinstalls only when pyproject.toml changed since the last install (a stamp file).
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

#!/usr/bin/env bash
# Tests of the Python client against a real pelican server, from a clean virtual environment.
#
#   clients/python/run_tests.sh
#
# Environment:
#   PELICAN_BIN      server binary (relative paths are from the repository root);
#                    default target/debug/pelican
#   PELICAN_PY_VENV  virtual environment to create or reuse; default a temporary one, removed
#                    at exit
#   PYTHON           interpreter that creates the venv; default python3.11, else python3
#
# Steps: install the pinned requirements and the package (a real, non-editable install), check
# that the committed stubs are exactly what generate.py produces from proto/, run pytest.
# Exits non-zero on any failure.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
repo="$(cd "$here/../.." && pwd)"

python="${PYTHON:-}"
if [[ -z "$python" ]]; then
    if command -v python3.11 >/dev/null 2>&1; then python=python3.11; else python=python3; fi
fi

if [[ -n "${PELICAN_PY_VENV:-}" ]]; then
    venv="$PELICAN_PY_VENV"
else
    tmp="$(mktemp -d -t pelican-pyclient-XXXXXX)"
    trap 'rm -rf "$tmp"' EXIT
    venv="$tmp/venv"
fi

bin="${PELICAN_BIN:-target/debug/pelican}"
[[ "$bin" = /* ]] || bin="$repo/$bin"
if [[ ! -x "$bin" ]]; then
    echo "run_tests.sh: pelican server binary not found at $bin (build it or set PELICAN_BIN)" >&2
    exit 1
fi

echo "== python client: venv $venv ($("$python" --version 2>&1))"
[[ -x "$venv/bin/python" ]] || "$python" -m venv "$venv"
vpy="$venv/bin/python"
pip=("$vpy" -m pip --disable-pip-version-check --no-input --quiet)
"${pip[@]}" install -r "$here/requirements-dev.txt"
# The build backend is pinned in requirements-dev.txt, so no isolated build env is fetched.
"${pip[@]}" install --no-deps --no-build-isolation --force-reinstall "$here"

echo "== python client: stubs match proto/"
"$vpy" "$here/generate.py" --check

echo "== python client: pytest against $bin"
cd "$here"
PELICAN_BIN="$bin" "$vpy" -m pytest -p no:cacheprovider -q tests

#!/usr/bin/env bash
# Creates (once) the Python venv under target/ that the Ray package's tests use
# (tests/ray.rs): python/requirements-test.txt, and python/ itself installed editable,
# which gives the `rigidflow-ray` command. Prints its python path.
# Usage: PY=$(scripts/ray-pyenv.sh)
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
venv="$root/target/ray-venv"
stamp="$venv/.rigidflow-requirements"
req="$root/python/requirements-test.txt"
if [ ! -x "$venv/bin/python" ] || ! cat "$req" "$root/python/pyproject.toml" | cmp -s - "$stamp"; then
  python3 -m venv "$venv" >&2
  "$venv/bin/pip" install --quiet --disable-pip-version-check -r "$req" -e "$root/python" >&2
  cat "$req" "$root/python/pyproject.toml" > "$stamp"
fi
echo "$venv/bin/python"

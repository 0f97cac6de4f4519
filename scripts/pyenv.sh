#!/usr/bin/env bash
# Creates (once) the Python venv under target/ that rigidflow's cross-checks use, with
# Foxglove's MCAP reader/writer and numpy/Pillow, and prints its python path.
# Usage: PY=$(scripts/pyenv.sh)
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
venv="$root/target/pyvenv"
stamp="$venv/.rigidflow-requirements"
req="$root/scripts/requirements.txt"
if [ ! -x "$venv/bin/python" ] || ! cmp -s "$req" "$stamp"; then
  python3 -m venv "$venv" >&2
  "$venv/bin/pip" install --quiet --disable-pip-version-check -r "$req" >&2
  cp "$req" "$stamp"
fi
echo "$venv/bin/python"

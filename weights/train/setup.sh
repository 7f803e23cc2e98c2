#!/usr/bin/env bash
# Creates the Python environment of weights/train: a venv with requirements.txt's pins.
#
#   bash weights/train/setup.sh            # into weights/train/.venv
#   TFGRASP_VENV=/somewhere bash weights/train/setup.sh
#
# Prints the venv's python on the last line. Re-running it on an existing venv only
# installs what is missing.
set -euo pipefail
here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
venv=${TFGRASP_VENV:-$here/.venv}
python=${PYTHON:-python3}
if [ ! -x "$venv/bin/python" ]; then
  "$python" -m venv "$venv"
fi
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check -r "$here/requirements.txt"
echo "$venv/bin/python"

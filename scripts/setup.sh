#!/usr/bin/env bash
# Set up SCOUT on a fresh machine: Debian run-time libraries, a virtual environment, the package and its extras.
# Usage: scripts/setup.sh [VENV_DIR] [EXTRAS]   (defaults: .venv, all,bridge,dev)
set -euo pipefail
cd "$(dirname "$0")/.."
venv=${1:-.venv}
extras=${2:-all,bridge,dev}
python=${PYTHON:-python3}

missing=()
while read -r pkg; do
  [[ -z "$pkg" || "$pkg" == \#* ]] && continue
  dpkg -s "$pkg" >/dev/null 2>&1 || missing+=("$pkg")
done < scripts/system-packages.txt
if ((${#missing[@]})); then
  if command -v apt-get >/dev/null 2>&1; then
    sudo=""
    if [[ $(id -u) -ne 0 ]]; then sudo="sudo -n"; fi
    echo "setup: installing Debian packages: ${missing[*]}"
    $sudo apt-get install -y --no-install-recommends "${missing[@]}" >/dev/null 2>&1 || {
      $sudo apt-get update >/dev/null && $sudo apt-get install -y --no-install-recommends "${missing[@]}" >/dev/null
    } || { echo "setup: could not install ${missing[*]}; install them yourself (apt-get install ${missing[*]})" >&2; exit 1; }
  else
    echo "setup: please install these system libraries: ${missing[*]}" >&2
  fi
fi

"$python" -c 'import sys; assert sys.version_info >= (3, 11), "SCOUT needs Python >= 3.11"'
[[ -x "$venv/bin/python" ]] || "$python" -m venv "$venv"
"$venv/bin/python" -m pip install --quiet --upgrade pip
# torch is pinned (==2.13.0) in pyproject: a looser requirement would pull a multi-GB CUDA build.
"$venv/bin/python" -m pip install --quiet -e ".[${extras}]"
echo "setup: ready ($venv, extras: $extras)"

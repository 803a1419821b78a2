#!/usr/bin/env bash
# The project's front door: set everything up, then run the main job or the tests.
#
#   bash scripts/run.sh repro   # set up, then `dvc repro` (the paper's simulation results)
#   bash scripts/run.sh test    # set up, then ruff, mypy and pytest
#
# Works on a fresh Debian or Ubuntu machine as root with Python 3.11 and nothing else;
# running it again only redoes what changed.
set -euo pipefail
cd "$(dirname "$0")/.."

PY=${PYTHON:-python3.11}
VENV=.venv

apt_packages=(libusb-1.0-0 libvulkan1 mesa-vulkan-drivers libgl1 libgomp1 git)

setup_system() {
  local missing=()
  for pkg in "${apt_packages[@]}"; do
    dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" || missing+=("$pkg")
  done
  if ((${#missing[@]})); then
    echo "setup: installing system packages: ${missing[*]}"
    if [ "$(id -u)" -ne 0 ]; then SUDO=sudo; else SUDO=; fi
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
  fi
}

setup_python() {
  command -v "$PY" >/dev/null || { echo "setup: $PY not found; install Python 3.11" >&2; exit 1; }
  [ -x "$VENV/bin/python" ] || "$PY" -m venv "$VENV"
  local stamp="$VENV/.installed-$(sha256sum pyproject.toml | cut -c1-16)"
  if [ ! -f "$stamp" ]; then
    echo "setup: installing the pinned Python dependencies into $VENV"
    "$VENV/bin/python" -m pip install -q --upgrade pip
    "$VENV/bin/python" -m pip install -q -e ".[dev]"
    rm -f "$VENV"/.installed-*
    touch "$stamp"
  fi
}

setup_repo() {
  # DVC needs a git repository (a fresh clone is one; a downloaded archive is not).
  [ -d .git ] || { git init -q && git add -A && git -c user.name=grind -c user.email=grind@localhost commit -qm "snapshot"; }
}

setup_system
setup_python
setup_repo
export PATH="$PWD/$VENV/bin:$PATH"
export MPLBACKEND=Agg

case "${1:-}" in
  repro)
    shift
    dvc repro "$@"
    echo "done: the report is reports/report.html; compare runs with \`.venv/bin/mlflow ui\`"
    ;;
  test)
    shift
    ruff check src tests
    ruff format --check src tests
    mypy
    pytest "$@"
    ;;
  *)
    echo "usage: bash scripts/run.sh repro|test" >&2
    exit 2
    ;;
esac

#!/usr/bin/env bash
# Set up everything the stack needs on a machine that has only CPython 3.11:
#   .venv/            virtual environment with the pinned wheels (requirements.lock), ROS 2 included
#   src/* packages    installed editable into .venv (console scripts acc-run, vehicle_sim, ...)
#   ros2_ws/install/  colcon build of the workspace (the layout `ros2 run` resolves)
# Idempotent: a second run only re-installs when requirements.lock changed.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD
VENV=${ACC_VENV:-$ROOT/.venv}
PACKAGES=(acc_common vehicle_sim acc_outer adaptive_inner rls_monitor safety_supervisor acc_studies
          acc_recordings acc_bringup)

python=${PYTHON:-}
if [ -z "$python" ]; then
  for candidate in python3.11 python3; do
    if command -v "$candidate" >/dev/null 2>&1 &&
       "$candidate" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))'; then
      python=$candidate; break
    fi
  done
fi
if [ -z "$python" ]; then
  echo "setup: CPython 3.11 is required (the ROS 2 Kilted wheels are built for it); set PYTHON=" >&2
  exit 1
fi

# Progress: four numbered steps with the time so far; on a terminal the wheels are counted as
# pip takes them (about 100 s in all on a fresh machine here, most of it the wheels).
started=$SECONDS
step() { echo "setup [$1/4] $2 ($((SECONDS - started)) s so far)"; }

lock_hash=$(sha256sum requirements.lock | cut -d' ' -f1)
if [ ! -x "$VENV/bin/python" ] || [ "$(cat "$VENV/.lock-hash" 2>/dev/null)" != "$lock_hash" ]; then
  step 1 "creating $VENV with $($python --version) and the pinned wheels"
  "$python" -m venv "$VENV"
  # The machine's pip configuration may name extra local indexes that do not exist; their
  # warnings are noise, real errors still stop the setup.
  if [ -t 1 ]; then
    wheels=$(grep -cE '^[A-Za-z0-9]' requirements.lock)
    "$VENV/bin/python" -m pip install --disable-pip-version-check --progress-bar off \
      -r requirements.lock 2> >(grep -v '^WARNING: Location' >&2) |
      { k=0; while IFS= read -r line; do
          case $line in Collecting*|Processing*) k=$((k + 1))
            printf '\rsetup [1/4] wheels %d/%d' "$k" "$wheels";; esac
        done; printf '\rsetup [1/4] %d pinned wheels installed\n' "$wheels"; }
    [ "${PIPESTATUS[0]}" -eq 0 ] || { echo "setup: installing the wheels failed" >&2; exit 1; }
  else
    "$VENV/bin/python" -m pip install --quiet --disable-pip-version-check -r requirements.lock \
      2> >(grep -v '^WARNING: Location' >&2)
  fi
  echo "$lock_hash" > "$VENV/.lock-hash"
else
  step 1 "$VENV has the pinned wheels already"
fi

# Editable installs: source changes take effect without reinstalling.
missing=()
# A package is (re)installed when it is missing or its setup.py/setup.cfg changed since (new
# console scripts, data files).
for pkg in "${PACKAGES[@]}"; do
  stamp="$VENV/.installed-$pkg"
  if ! "$VENV/bin/python" -c "import $pkg" >/dev/null 2>&1 || [ ! -f "$stamp" ] ||
      [ "src/$pkg/setup.py" -nt "$stamp" ] || [ "src/$pkg/setup.cfg" -nt "$stamp" ]; then
    missing+=("-e" "src/$pkg")
    # its console scripts are rewritten: none a moved script left behind stays on PATH
    rm -rf "$VENV/lib/$pkg"
  fi
done
if [ ${#missing[@]} -gt 0 ]; then
  step 2 "installing the stack's $((${#missing[@]} / 2)) packages into $VENV (editable)"
  if ! "$VENV/bin/python" -m pip install --quiet --disable-pip-version-check --no-deps \
      --no-build-isolation "${missing[@]}" > "$VENV/editable-install.log" 2>&1; then
    grep -v '^WARNING: Location' "$VENV/editable-install.log" >&2
    echo "setup: installing the packages failed (log: $VENV/editable-install.log)" >&2
    exit 1
  fi
  for pkg in "${PACKAGES[@]}"; do touch "$VENV/.installed-$pkg"; done
else
  step 2 "the stack's packages are installed (editable)"
fi

# Console scripts on PATH: the packages' setup.cfg sends scripts to lib/<pkg>/ (the layout
# `ros2 run` resolves), which pip's editable install follows too; link them into bin/.
for pkg in "${PACKAGES[@]}"; do
  for script in "$VENV/lib/$pkg"/*; do
    [ -f "$script" ] && [ -x "$script" ] && ln -sf "../lib/$pkg/$(basename "$script")" \
      "$VENV/bin/$(basename "$script")"
  done
done

# colcon workspace: what `ros2 run <pkg> <exe>` resolves on a ROS 2 installation.
step 3 "colcon build in ros2_ws/ (the layout ros2 run resolves)"
(
  cd ros2_ws
  export AMENT_PREFIX_PATH="$VENV${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
  "$VENV/bin/colcon" build --symlink-install --event-handlers console_cohesion- summary- >/dev/null 2>build.err ||
    { cat build.err >&2; exit 1; }
  rm -f build.err
)
step 4 "ready (activate with: source scripts/env.sh)"

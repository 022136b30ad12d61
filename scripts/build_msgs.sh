#!/usr/bin/env bash
# Build and install the interface package msg_defs/ (rc_verifier_msgs) into a venv
# that holds the ROS 2 Jazzy wheels from PyPI, and make that venv a ROS prefix for
# the ament_python package rc_verifier (launcher + ament index marker + package.xml).
#
#   usage: bash scripts/build_msgs.sh VENV        (the Makefile runs: bash scripts/build_msgs.sh .venv)
#
# Plain cmake, build dir build/msg_defs in the repo, install prefix = VENV.
# scripts/fix_wheel_targets.cmake is passed as CMAKE_PROJECT_INCLUDE to repair the
# wheels' exported include dirs (see shared/notes/ros2-from-pypi.md). Safe to rerun.
# VERBOSE=1 streams the cmake output instead of writing it to build/msg_defs.log.
set -Eeuo pipefail  # -E: the ERR trap also fires inside functions

STEP="argument check"
LOG=""
on_error() {
  local rc=$?
  if [[ -n "$LOG" && -s "$LOG" && "${VERBOSE:-0}" != "1" ]]; then
    echo "---- last lines of $LOG ----" >&2
    tail -n 40 "$LOG" >&2 || true
    echo "----" >&2
  fi
  echo "build_msgs.sh: FAILED during '$STEP' (exit $rc)${LOG:+; full log: $LOG}" >&2
  exit "$rc"
}
trap on_error ERR

if [[ $# -ne 1 ]]; then
  echo "build_msgs.sh: FAILED: usage: bash scripts/build_msgs.sh VENV" >&2
  exit 2
fi

REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV_ARG="$1"
[[ "$VENV_ARG" = /* ]] || VENV_ARG="$PWD/$VENV_ARG"
if [[ ! -x "$VENV_ARG/bin/python" ]]; then
  echo "build_msgs.sh: FAILED: '$1' is not a venv ($VENV_ARG/bin/python missing); run 'make setup' first" >&2
  exit 2
fi
VENV="$(cd "$VENV_ARG" && pwd)"
PY="$VENV/bin/python"
SRC="$REPO/msg_defs"
BUILD="$REPO/build/msg_defs"
FIX="$REPO/scripts/fix_wheel_targets.cmake"
LOG="$REPO/build/msg_defs.log"
mkdir -p "$REPO/build"
: > "$LOG"

# Run a command, its output into $LOG (or to the terminal with VERBOSE=1).
run() {
  if [[ "${VERBOSE:-0}" == "1" ]]; then
    "$@"
  else
    "$@" >>"$LOG" 2>&1
  fi
}

STEP="tool check: cmake not on PATH (apt-get install cmake g++)"
command -v cmake >/dev/null
[[ -d "$VENV/share/rosidl_default_generators" ]] \
  || { STEP="tool check: rosidl_default_generators not in $VENV (pip install -e '.[ros]')"; false; }

# The venv is the prefix for everything ROS; the wheels' .pth bootstrap puts VENV/lib on
# LD_LIBRARY_PATH only if it has not run yet, so start every Python here afresh.
export AMENT_PREFIX_PATH="$VENV${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
export CMAKE_PREFIX_PATH="$VENV${CMAKE_PREFIX_PATH:+:$CMAKE_PREFIX_PATH}"
export PATH="$VENV/bin:$PATH"
unset _ROS_WHEELS_BOOTSTRAP_COMPLETE

# A cache from another source tree, prefix or interpreter cannot be reconfigured: start over.
STEP="check of the existing build dir"
if [[ -f "$BUILD/CMakeCache.txt" ]]; then
  cache_val() { sed -n "s/^$1:[A-Z]*=//p" "$BUILD/CMakeCache.txt"; }
  if [[ "$(cache_val CMAKE_HOME_DIRECTORY)" != "$SRC" \
     || "$(cache_val CMAKE_INSTALL_PREFIX)" != "$VENV" \
     || "$(cache_val Python3_EXECUTABLE)" != "$PY" ]]; then
    echo "build_msgs.sh: stale $BUILD (other source, prefix or python): removing it"
    rm -rf "$BUILD"
  fi
fi

STEP="cmake configure"
echo "build_msgs.sh: building rc_verifier_msgs into $VENV (log: $LOG)"
run cmake -S "$SRC" -B "$BUILD" \
  -DCMAKE_BUILD_TYPE=Release \
  -DCMAKE_INSTALL_PREFIX="$VENV" \
  -DCMAKE_PREFIX_PATH="$VENV" \
  -DPython3_EXECUTABLE="$PY" \
  -DPython3_FIND_VIRTUALENV=ONLY \
  -DCMAKE_PROJECT_INCLUDE="$FIX" \
  -DBUILD_TESTING=OFF

STEP="cmake build"
run cmake --build "$BUILD" --parallel "$(nproc 2>/dev/null || echo 2)"

STEP="cmake install"
run cmake --install "$BUILD"

# ament_python package rc_verifier: what colcon would install but `pip install -e` does not.
STEP="install of the rc_verifier launcher and ament index entries"
install -d "$VENV/lib/rc_verifier"
launcher="$VENV/lib/rc_verifier/node"
tmp="$(mktemp "$VENV/lib/rc_verifier/.node.XXXXXX")"
cat >"$tmp" <<'LAUNCHER'
#!/usr/bin/env bash
# rc_verifier node launcher (installed by scripts/build_msgs.sh): what `ros2 run rc_verifier node` runs.
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
exec "$here/../../bin/python" -m rc_verifier.ros.node "$@"
LAUNCHER
chmod 755 "$tmp"
mv -f "$tmp" "$launcher"
install -D -m 644 /dev/null "$VENV/share/ament_index/resource_index/packages/rc_verifier"
install -D -m 644 "$REPO/package.xml" "$VENV/share/rc_verifier/package.xml"

STEP="import check (from rc_verifier_msgs.msg import VerificationStatus; from rc_verifier_msgs.action import Verify)"
run "$PY" -c "from rc_verifier_msgs.msg import VerificationStatus; from rc_verifier_msgs.action import Verify"

echo "build_msgs.sh: OK: rc_verifier_msgs installed into $VENV; launcher $launcher"

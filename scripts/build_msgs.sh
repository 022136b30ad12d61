#!/usr/bin/env bash
# Build and install the interface package msg_defs/ (rc_verifier_msgs) into a venv
# that holds the ROS 2 Jazzy wheels from PyPI, and make that venv a ROS prefix for
# the ament_python package rc_verifier (lib/rc_verifier launchers + ament index marker + package.xml).
#
#   usage: bash scripts/build_msgs.sh VENV                 (the Makefile runs: bash scripts/build_msgs.sh .venv)
#          bash scripts/build_msgs.sh --fix-targets VENV   (only the repair below; make setup runs it after pip)
#
# The repair: the wheels' exported CMake targets (VENV/share/*/cmake/*.cmake) name the include
# dirs of the machine the wheels were built on (/opt/python/cp311-cp311/include/python3.11 and
# its numpy/_core/include); CMake refuses imported targets whose include dirs do not exist.
# Every such entry that does not exist here is rewritten, in place, to this interpreter's
# include dir and numpy.get_include() (see shared/notes/ros2-from-pypi.md). Entries that
# exist are left alone, so the repair is idempotent; a pip reinstall of a message wheel
# brings the wrong paths back, and `make setup` repairs them again. After it, a plain
# `colcon build --paths . msg_defs` (venv activated) needs no extra CMake arguments.
#
# Plain cmake, build dir build/msg_defs in the repo, install prefix = VENV. Safe to rerun.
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

FIX_ONLY=0
if [[ $# -eq 2 && "$1" == "--fix-targets" ]]; then
  FIX_ONLY=1
  shift
fi
if [[ $# -ne 1 ]]; then
  echo "build_msgs.sh: FAILED: usage: bash scripts/build_msgs.sh [--fix-targets] VENV" >&2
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

# Rewrite the wheels' non-existent Python/numpy include dirs in VENV/share/*/cmake/*.cmake (see the top).
fix_wheel_targets() {
  "$PY" - "$VENV" <<'PYFIX'
"""Rewrite INTERFACE_INCLUDE_DIRECTORIES entries that name another machine's Python or numpy headers."""
import os
import re
import sys
import sysconfig
from pathlib import Path

import numpy

venv = Path(sys.argv[1])
py_inc, np_inc = sysconfig.get_paths()["include"], numpy.get_include()
for header in (os.path.join(py_inc, "Python.h"), os.path.join(np_inc, "numpy", "arrayobject.h")):
    if not os.path.isfile(header):
        sys.exit(f"{header} is missing ({sys.executable}): the Python development headers are needed")
prop = re.compile(r'(INTERFACE_INCLUDE_DIRECTORIES\s+")([^"]*)(")')


def fix(entry: str) -> str:
    """This machine's dir for an entry that names a missing Python or numpy include dir; else the entry."""
    if "$" in entry or os.path.exists(entry):  # generator expressions, ${_IMPORT_PREFIX}, existing dirs
        return entry
    if re.search(r"/numpy/(_core|core)/include$", entry):
        return np_inc
    if re.search(r"/include/python3\.[0-9]+m?$", entry):
        return py_inc
    return entry


def rewrite(m: re.Match) -> str:
    old = m[2].split(";")
    new = [fix(e) for e in old]
    return m[0] if new == old else m[1] + ";".join(dict.fromkeys(new)) + m[3]


changed = 0
for f in sorted(venv.glob("share/*/cmake/*.cmake")):
    text = f.read_text()
    if "INTERFACE_INCLUDE_DIRECTORIES" not in text:
        continue
    new_text = prop.sub(rewrite, text)
    if new_text != text:
        tmp = f.with_name(f".{f.name}.rcv-tmp")
        tmp.write_text(new_text)
        os.chmod(tmp, f.stat().st_mode & 0o7777)
        os.replace(tmp, f)  # atomic: a concurrent cmake reads the old or the new file, never half of one
        changed += 1
print(f"build_msgs.sh: wheel CMake targets: rewrote {changed} file(s) in {venv}/share -> {py_inc}; {np_inc}")
PYFIX
}

if [[ "$FIX_ONLY" == "1" ]]; then
  STEP="repair of the wheels' exported CMake targets"
  unset _ROS_WHEELS_BOOTSTRAP_COMPLETE
  fix_wheel_targets
  exit 0
fi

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

STEP="repair of the wheels' exported CMake targets"
fix_wheel_targets

STEP="cmake configure"
echo "build_msgs.sh: building rc_verifier_msgs into $VENV (log: $LOG)"
run cmake -S "$SRC" -B "$BUILD" \
  -DCMAKE_BUILD_TYPE=Release \
  -DCMAKE_INSTALL_PREFIX="$VENV" \
  -DCMAKE_PREFIX_PATH="$VENV" \
  -DPython3_EXECUTABLE="$PY" \
  -DPython3_FIND_VIRTUALENV=ONLY \
  -DBUILD_TESTING=OFF

STEP="cmake build"
run cmake --build "$BUILD" --parallel "$(nproc 2>/dev/null || echo 2)"

STEP="cmake install"
run cmake --install "$BUILD"

# ament_python package rc_verifier: what colcon installs but `pip install -e` does not. pip puts the
# console scripts (setup.py) in VENV/bin; `ros2 run rc_verifier <exe>` and the launch file look in
# VENV/lib/rc_verifier. These launchers run the same entry points (MODULE:main); where the module has
# exit_now (rc_verifier.ros.node), they end through it as `python -m` does: the interpreter's teardown
# took ~0.7 s more after SIGINT here, a third of the node's 2 s exit promise.
STEP="install of the rc_verifier launchers and ament index entries"
install -d "$VENV/lib/rc_verifier"
write_launcher() {  # NAME MODULE: VENV/lib/rc_verifier/NAME runs MODULE:main, like setup.py's console script
  local tmp
  tmp="$(mktemp "$VENV/lib/rc_verifier/.$1.XXXXXX")"
  cat >"$tmp" <<LAUNCHER
#!$PY
# rc_verifier launcher (written by scripts/build_msgs.sh; setup.py declares the console script $1 = $2:main):
# what \`ros2 run rc_verifier $1\` runs in this venv.
import sys

import $2 as entry

if __name__ == "__main__":
    getattr(entry, "exit_now", sys.exit)(entry.main())
LAUNCHER
  chmod 755 "$tmp"
  mv -f "$tmp" "$VENV/lib/rc_verifier/$1"
}
write_launcher node rc_verifier.ros.node
write_launcher example_controller rc_verifier.ros.example_controller
launcher="$VENV/lib/rc_verifier/node"
install -D -m 644 /dev/null "$VENV/share/ament_index/resource_index/packages/rc_verifier"
install -D -m 644 "$REPO/package.xml" "$VENV/share/rc_verifier/package.xml"

STEP="import check (from rc_verifier_msgs.msg import VerificationStatus; from rc_verifier_msgs.action import Verify)"
run "$PY" -c "from rc_verifier_msgs.msg import VerificationStatus; from rc_verifier_msgs.action import Verify"

echo "build_msgs.sh: OK: rc_verifier_msgs installed into $VENV; launcher $launcher"

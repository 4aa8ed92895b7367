#!/usr/bin/env bash
# Set up .venv at the repository root: pinned requirements (ROS 2 Jazzy wheels and the
# rest), brain_motion_msgs built with cmake and installed into the venv, and this package
# installed (editable). Idempotent and quick when nothing changed: each step keeps a
# stamp (hash of its inputs) in .venv/.bm_stamps/.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="$ROOT/.venv"
STAMPS="$VENV/.bm_stamps"
log() { printf '[setup] %s\n' "$*" >&2; }

hash_of() { (cd "$ROOT" && cat "$@" | sha256sum | cut -c1-16); }
up_to_date() { [ -f "$STAMPS/$1" ] && [ "$(cat "$STAMPS/$1")" = "$2" ]; }
stamp() { mkdir -p "$STAMPS"; printf '%s' "$2" > "$STAMPS/$1"; }

PY="${BRAIN_MOTION_PYTHON:-}"
if [ -z "$PY" ]; then
  for c in python3.11 python3.12 python3; do
    if command -v "$c" >/dev/null 2>&1; then PY="$c"; break; fi
  done
fi
if [ ! -x "$VENV/bin/python" ]; then
  ver=$("$PY" -c 'import sys; print("%d.%d" % sys.version_info[:2])')
  case "$ver" in 3.11|3.12) ;; *) log "Python $ver found; the ROS 2 Jazzy wheels need CPython 3.11 or 3.12"; exit 1;; esac
  log "creating .venv with $PY ($ver)"
  "$PY" -m venv "$VENV"
fi

req_hash=$(hash_of requirements.txt)
if ! up_to_date requirements "$req_hash"; then
  log "installing pinned requirements (about a minute on a fresh machine)"
  mkdir -p "$STAMPS"
  if ! "$VENV/bin/python" -m pip install --disable-pip-version-check -r "$ROOT/requirements.txt" \
      >"$STAMPS/pip.log" 2>&1; then
    grep -v "Location 'file:" "$STAMPS/pip.log" | tail -30 >&2; log "pip install failed"; exit 1
  fi
  stamp requirements "$req_hash"
  rm -f "$STAMPS/msgs" "$STAMPS/package"
fi

build_msgs() {
  log "building brain_motion_msgs with cmake into .venv"
  BUILD="$VENV/.bm_build/brain_motion_msgs"
  rm -rf "$BUILD"; mkdir -p "$BUILD"
  export AMENT_PREFIX_PATH="$VENV"
  if ! cmake -S "$ROOT/msg_defs" -B "$BUILD" \
      -DCMAKE_PREFIX_PATH="$VENV" -DCMAKE_INSTALL_PREFIX="$VENV" \
      -DPython3_EXECUTABLE="$VENV/bin/python" -DBUILD_TESTING=OFF \
      >"$BUILD/configure.log" 2>&1; then
    cat "$BUILD/configure.log" >&2; log "cmake configure of brain_motion_msgs failed"; return 1
  fi
  if grep -qi "error" "$BUILD/configure.log"; then
    grep -i -B2 -A2 "error" "$BUILD/configure.log" >&2; log "cmake configure printed an error"; return 1
  fi
  if ! cmake --build "$BUILD" -j "$(nproc)" >"$BUILD/build.log" 2>&1; then
    tail -40 "$BUILD/build.log" >&2; log "build of brain_motion_msgs failed"; return 1
  fi
  if ! cmake --install "$BUILD" >"$BUILD/install.log" 2>&1; then
    tail -20 "$BUILD/install.log" >&2; log "install of brain_motion_msgs failed"; return 1
  fi
  stamp msgs "$msgs_hash"
}

install_package() {
  log "installing brain_motion_node (editable, kernels compiled) into .venv"
  if ! "$VENV/bin/python" -m pip install --disable-pip-version-check --no-deps \
      --no-build-isolation -e "$ROOT" >"$STAMPS/pip-package.log" 2>&1; then
    grep -v "Location 'file:" "$STAMPS/pip-package.log" | tail -30 >&2; log "installing the package failed"; return 1
  fi
  stamp package "$pkg_hash"
}

msgs_hash=$(hash_of msg_defs/CMakeLists.txt msg_defs/package.xml msg_defs/cmake/*.cmake msg_defs/msg/*.msg)
# the editable install also compiles brain_motion_node/core/kernels.py with Cython (setup.py):
# redo it when that file changes or its build is gone
pkg_hash=$(hash_of setup.py setup.cfg package.xml brain_motion_node/core/kernels.py)
need_package=0
if ! up_to_date package "$pkg_hash" || [ ! -x "$VENV/bin/brain-motion" ] \
    || ! compgen -G "$ROOT/brain_motion_node/core/_ckernels*.so" >/dev/null; then
  need_package=1
fi
# the two builds are independent (the package's build needs no message type): on a fresh
# machine the message build and the kernels' compile run side by side (about 25 s less)
msgs_pid=""
if ! up_to_date msgs "$msgs_hash"; then
  if [ "$need_package" = 1 ]; then
    build_msgs & msgs_pid=$!
  else
    build_msgs || exit 1
  fi
fi
pkg_ok=0
if [ "$need_package" = 1 ]; then
  install_package && pkg_ok=1
else
  pkg_ok=1
fi
if [ -n "$msgs_pid" ] && ! wait "$msgs_pid"; then
  exit 1
fi
[ "$pkg_ok" = 1 ] || exit 1
kernels=$("$VENV/bin/python" -c 'from brain_motion_node.core import kernels; print(kernels.describe())')
[ "$kernels" = compiled ] || log "per-sample kernels: $kernels (same numbers, slower)"

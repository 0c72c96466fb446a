#!/usr/bin/env bash
# Install the onboard role of Ring-Rotor on the vehicle's computer (Jetson, JetPack 5/6), from
# this checkout and its lock file (uv.lock): the exact versions CI tested, wheels only.
#
#   sudo deploy/install-onboard.sh [--dry-run] [--prefix /opt/ringrotor] [--python PATH]
#                                  [--root DIR] [--start]
#
# Steps (each is skipped when already done, so a re-run changes nothing):
#   1. uv (pinned) into PREFIX/tools, through the system Python's venv + pip (any Python >= 3.8)
#   2. a Python >= 3.11 that leaves the system one alone: uv's managed CPython 3.11 under
#      PREFIX/python (or --python PATH to use one you have)
#   3. the onboard role from uv.lock into PREFIX/.venv (no matplotlib, no simulator deps)
#   4. the system user 'ringrotor' (group dialout: the serial ports), /var/lib/ringrotor/{cache,logs}
#   5. /etc/ringrotor/onboard.toml from deploy/onboard.toml (the secure example) if absent;
#      an existing config is never overwritten
#   6. the systemd unit and the udev rule (/dev/ringservo)
#   7. the NMPC solver built into /var/lib/ringrotor/cache with the system gcc, so the first
#      start compiles nothing
# --dry-run prints every step and changes nothing. --root DIR installs under DIR (a staging
# tree: no user, no systemctl/udevadm), which is how the tests run it for real.
set -euo pipefail

UV_VERSION=0.13.15
PYTHON_VERSION=3.11
PREFIX=/opt/ringrotor
ROOT=""
PYTHON=""
DRY_RUN=0
START=0
SRC="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"

die() { echo "install-onboard: error: $*" >&2; exit 2; }
usage() { sed -n '2,22p' "$0" | sed 's/^# \{0,1\}//'; }

while [ $# -gt 0 ]; do
  case "$1" in
    --dry-run) DRY_RUN=1 ;;
    --start) START=1 ;;
    --prefix) [ $# -ge 2 ] || die "--prefix needs a directory"; PREFIX="$2"; shift ;;
    --python) [ $# -ge 2 ] || die "--python needs an interpreter path"; PYTHON="$2"; shift ;;
    --root) [ $# -ge 2 ] || die "--root needs a directory"; ROOT="$2"; shift ;;
    -h|--help) usage; exit 0 ;;
    *) die "unknown option $1 (see --help)" ;;
  esac
  shift
done
case "$PREFIX" in /*) ;; *) die "--prefix must be an absolute path, got $PREFIX" ;; esac
if [ -n "$ROOT" ]; then
  case "$ROOT" in /*) ;; *) die "--root must be an absolute path, got $ROOT" ;; esac
fi
[ -f "$SRC/uv.lock" ] || die "no uv.lock in $SRC: run from a checkout of the repository"

P="$ROOT$PREFIX"                 # where things land
ETC="$ROOT/etc/ringrotor"
VAR="$ROOT/var/lib/ringrotor"
UNIT_DIR="$ROOT/etc/systemd/system"
UDEV_DIR="$ROOT/etc/udev/rules.d"
UV="$P/tools/bin/uv"
STEP=0

step() { STEP=$((STEP + 1)); echo "[$STEP] $*"; }
run() {                          # print, then run unless --dry-run
  echo "    + $*"
  [ "$DRY_RUN" = 1 ] || "$@"
}
system() {                       # like run, but only on a real system (not with --root)
  if [ -n "$ROOT" ]; then echo "    - skipped under --root: $*"; else run "$@"; fi
}
install_file() {                 # install_file MODE SRC DST: copy when absent or different
  local mode="$1" src="$2" dst="$3"
  if [ -f "$dst" ] && cmp -s "$src" "$dst"; then echo "    = unchanged: $dst"; return 1; fi
  run install -D -m "$mode" "$src" "$dst"
}

echo "install-onboard: Ring-Rotor onboard role from $SRC into $P$([ "$DRY_RUN" = 1 ] && echo ' (dry run: nothing is changed)')"
if [ "$DRY_RUN" = 0 ] && [ -z "$ROOT" ] && [ "$(id -u)" != 0 ]; then
  die "run as root (sudo), or use --dry-run / --root DIR"
fi

step "uv $UV_VERSION in $P/tools"
uv_version() { "$1" --version 2>/dev/null | awk '{print $2}'; }
if [ -x "$UV" ] && [ "$(uv_version "$UV")" = "$UV_VERSION" ]; then
  echo "    = unchanged: $UV"
elif command -v uv >/dev/null && [ "$(uv_version "$(command -v uv)")" = "$UV_VERSION" ]; then
  UV="$(command -v uv)"
  echo "    = using $UV (version $UV_VERSION on PATH)"
else
  command -v python3 >/dev/null || die "python3 not found (apt-get install python3 python3-venv)"
  run python3 -m venv "$P/tools"
  run "$P/tools/bin/python" -m pip install -q "uv==$UV_VERSION"
fi

step "Python >= $PYTHON_VERSION (the system Python is left alone)"
if [ -n "$PYTHON" ]; then
  "$PYTHON" -c 'import sys; sys.exit(sys.version_info < (3, 11))' 2>/dev/null \
    || die "--python $PYTHON is not a Python >= 3.11"
  echo "    = using $PYTHON"
  PY_SPEC="$PYTHON"
else
  export UV_PYTHON_INSTALL_DIR="$P/python"
  run "$UV" python install "$PYTHON_VERSION"
  PY_SPEC="$PYTHON_VERSION"
fi

step "onboard role from uv.lock into $P/.venv (wheels only)"
export UV_PROJECT_ENVIRONMENT="$P/.venv" UV_PYTHON_PREFERENCE=only-managed
[ -n "$PYTHON" ] && export UV_PYTHON_PREFERENCE=system
run "$UV" sync --project "$SRC" --frozen --extra onboard --no-editable --no-dev --compile-bytecode \
    --no-build --python "$PY_SPEC"

step "user ringrotor and its directories"
if [ -n "$ROOT" ] || id ringrotor >/dev/null 2>&1; then
  echo "    = user: $( [ -n "$ROOT" ] && echo 'skipped under --root' || echo 'ringrotor exists')"
else
  run useradd --system --home-dir /var/lib/ringrotor --shell /usr/sbin/nologin --groups dialout ringrotor
fi
for d in "$VAR/cache" "$VAR/logs" "$ETC"; do
  if [ -d "$d" ]; then echo "    = unchanged: $d"; else run mkdir -p "$d"; fi
done
system chown -R ringrotor:ringrotor "$VAR"

step "config $ETC/onboard.toml (never overwritten)"
if [ -f "$ETC/onboard.toml" ]; then
  echo "    = kept the existing $ETC/onboard.toml (compare with $SRC/deploy/onboard.toml)"
else
  run install -D -m 0640 "$SRC/deploy/onboard.toml" "$ETC/onboard.toml"
  system chgrp ringrotor "$ETC/onboard.toml"
fi

step "systemd unit and udev rule"
UNIT_CHANGED=0
if install_file 0644 "$SRC/deploy/ringrotor-onboard.service" "$UNIT_DIR/ringrotor-onboard.service"; then
  UNIT_CHANGED=1
fi
if install_file 0644 "$SRC/deploy/99-ringservo.rules" "$UDEV_DIR/99-ringservo.rules"; then
  system udevadm control --reload
  system udevadm trigger --subsystem-match=tty
fi
if [ "$UNIT_CHANGED" = 1 ]; then system systemctl daemon-reload; fi
system systemctl enable ringrotor-onboard.service

step "NMPC solver into $VAR/cache (system gcc; the first start compiles nothing)"
command -v gcc >/dev/null || [ "$DRY_RUN" = 1 ] || die "gcc not found (apt-get install gcc)"
if [ -n "$ROOT" ]; then
  run env RINGROTOR_CACHE_DIR="$VAR/cache" "$P/.venv/bin/ringrotor-onboard" build-solver --config "$ETC/onboard.toml"
else
  run runuser -u ringrotor -- env RINGROTOR_CACHE_DIR="$VAR/cache" "$P/.venv/bin/ringrotor-onboard" build-solver \
      --config "$ETC/onboard.toml"
fi

if [ "$START" = 1 ]; then
  step "start the service"
  system systemctl restart ringrotor-onboard.service
fi
echo "install-onboard: done$([ "$DRY_RUN" = 1 ] && echo ' (dry run)'). Next: edit $ETC/onboard.toml, then 'ringrotor-onboard check --config /etc/ringrotor/onboard.toml' (docs/operations.md)"

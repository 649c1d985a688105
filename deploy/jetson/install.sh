#!/usr/bin/env bash
# Install FOAM on the vehicle's computer (a Jetson with JetPack's Python 3, or any Linux):
# a venv in /opt/foam/venv without the sim extras (with the recorder's), the systemd units, the udev rule,
# /etc/foam/foam.toml (the paper's vehicle) and the onboard router's Zenoh config.
#
#   sudo deploy/jetson/install.sh            then edit /etc/foam/foam.toml, and
#   sudo systemctl enable --now foam.target
#
# DESTDIR=/some/root stages everything under that root without touching the system
# (no user, no systemctl, no udevadm): packagers and the tests use it.
set -euo pipefail

SRC="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
DESTDIR="${DESTDIR:-}"
PREFIX="${PREFIX:-/opt/foam}"
ETC="${ETC:-/etc/foam}"
UNITDIR="${UNITDIR:-/etc/systemd/system}"
UDEVDIR="${UDEVDIR:-/etc/udev/rules.d}"
PYTHON="${PYTHON:-python3}"
PIP_ARGS="${PIP_ARGS:-}"
# view: foam-record (foam@record, off unless enabled) and foam replay; EXTRAS= for none
EXTRAS="${EXTRAS-view}"

"$PYTHON" - <<'PY' || { echo "install.sh: FOAM needs Python >= 3.10" >&2; exit 1; }
import sys
sys.exit(sys.version_info < (3, 10))
PY

if [ -z "$DESTDIR" ] && ! id foam >/dev/null 2>&1; then
  useradd --system --home-dir /var/lib/foam --shell /usr/sbin/nologin \
          --groups dialout,video foam
fi

install -d "$DESTDIR$PREFIX" "$DESTDIR$PREFIX/doc" "$DESTDIR$ETC/zenoh" "$DESTDIR$UNITDIR" \
           "$DESTDIR$UDEVDIR"
"$PYTHON" -m venv "$DESTDIR$PREFIX/venv"
# shellcheck disable=SC2086  # PIP_ARGS is a list of flags
"$DESTDIR$PREFIX/venv/bin/python" -m pip install --quiet $PIP_ARGS "$SRC${EXTRAS:+[$EXTRAS]}"

# configuration: never overwrite what the operator has edited
if [ ! -e "$DESTDIR$ETC/foam.toml" ]; then
  install -m 0644 "$SRC/deploy/config/vehicle.toml" "$DESTDIR$ETC/foam.toml"
fi
if [ ! -e "$DESTDIR$ETC/zenoh/router.json5" ]; then
  install -m 0644 "$SRC/deploy/zenoh/router.json5" "$DESTDIR$ETC/zenoh/router.json5"
fi
install -m 0644 "$SRC"/deploy/jetson/foam@.service "$SRC"/deploy/jetson/foam-router.service \
                "$SRC"/deploy/jetson/foam.target "$DESTDIR$UNITDIR/"
install -m 0644 "$SRC/deploy/jetson/99-foam.rules" "$DESTDIR$UDEVDIR/"
install -m 0644 "$SRC"/docs/deploy.md "$SRC"/docs/security.md "$DESTDIR$PREFIX/doc/"

if [ -z "$DESTDIR" ]; then
  chown -R root:foam "$ETC" && chmod 0750 "$ETC"
  udevadm control --reload-rules && udevadm trigger --subsystem-match=tty || true
  systemctl daemon-reload
  echo "FOAM installed in $PREFIX. Edit $ETC/foam.toml, then: systemctl enable --now foam.target"
else
  echo "FOAM staged under $DESTDIR"
fi

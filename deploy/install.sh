#!/bin/sh
# Install wmra as a system service: a virtual environment in /opt/wmra, the configuration in /etc/wmra, the udev
# rule for the Kinova arm and the systemd unit. Run as root from a checkout:  sudo deploy/install.sh
# Re-running it upgrades wmra and keeps an existing /etc/wmra/wmra.toml.
set -eu

HERE=$(cd "$(dirname "$0")" && pwd)
SRC=$(dirname "$HERE")
PREFIX=${PREFIX:-/opt/wmra}
PYTHON=${PYTHON:-python3.11}

if [ "$(id -u)" -ne 0 ]; then
    echo "install.sh: run as root (sudo $0)" >&2
    exit 1
fi
command -v "$PYTHON" >/dev/null || { echo "install.sh: $PYTHON not found (wmra needs Python 3.11)" >&2; exit 1; }

# A system user without a login shell; plugdev gives it the Kinova device (see 99-kinova.rules).
getent group plugdev >/dev/null || groupadd --system plugdev
id -u wmra >/dev/null 2>&1 || useradd --system --home-dir /var/lib/wmra --shell /usr/sbin/nologin \
    --groups plugdev wmra

"$PYTHON" -m venv "$PREFIX/venv"
"$PREFIX/venv/bin/pip" install --quiet --upgrade pip
"$PREFIX/venv/bin/pip" install --quiet "$SRC"
# rerun collects usage analytics unless told not to (for root and for the service's user).
"$PREFIX/venv/bin/rerun" analytics disable >/dev/null 2>&1 || true
install -d -m 0750 -o wmra -g wmra /var/lib/wmra
runuser -u wmra -- env HOME=/var/lib/wmra "$PREFIX/venv/bin/rerun" analytics disable >/dev/null 2>&1 || true

install -d -m 0755 /etc/wmra
if [ -e /etc/wmra/wmra.toml ]; then
    echo "install.sh: keeping the existing /etc/wmra/wmra.toml (the new example is /etc/wmra/wmra.toml.example)"
    install -m 0644 "$HERE/wmra.toml" /etc/wmra/wmra.toml.example
else
    install -m 0644 "$HERE/wmra.toml" /etc/wmra/wmra.toml
fi
# Refuse to enable a service whose configuration does not validate (unknown keys, wrong types).
"$PREFIX/venv/bin/wmra" --config /etc/wmra/wmra.toml serve --help >/dev/null
"$PREFIX/venv/bin/python" -c "from controller.config import load_config; load_config('/etc/wmra/wmra.toml')"

install -d -m 0750 -o wmra -g wmra /var/lib/wmra /var/lib/wmra/recordings
install -m 0644 "$HERE/99-kinova.rules" /etc/udev/rules.d/99-kinova.rules
udevadm control --reload-rules && udevadm trigger --subsystem-match=usb || true
install -m 0644 "$HERE/wmra.service" /etc/systemd/system/wmra.service
systemctl daemon-reload
systemctl enable wmra.service
echo "install.sh: installed. Edit /etc/wmra/wmra.toml (driver, the user's mouth point), then: systemctl start wmra"

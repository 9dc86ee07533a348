#!/bin/sh
# Create the virtualenv and install rigcal with its test tools.
# Open3D's wheel links libusb-1.0.so.0: install it when we are root on
# Debian/Ubuntu, otherwise stop with the exact command to run.
set -eu
PYTHON=${PYTHON:-python3}
VENV=${VENV:-.venv}

if ! "$PYTHON" -c 'import sys; sys.exit(sys.version_info < (3, 11))' 2>/dev/null; then
    echo "rigcal needs Python >= 3.11 (found: $("$PYTHON" --version 2>&1)); set PYTHON=/path/to/python3.11" >&2
    exit 1
fi

have_libusb() { ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0' || ls /usr/lib/*/libusb-1.0.so.0 /lib/*/libusb-1.0.so.0 >/dev/null 2>&1; }
if ! have_libusb; then
    if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
        echo "installing libusb-1.0-0 (needed by Open3D)…"
        apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libusb-1.0-0 >/dev/null
    else
        echo "Open3D needs libusb-1.0; install it with: sudo apt-get install -y libusb-1.0-0" >&2
        exit 1
    fi
fi

if [ ! -x "$VENV/bin/python" ]; then
    if ! "$PYTHON" -m venv "$VENV" 2>/dev/null; then
        rm -rf "$VENV"
        echo "cannot create a virtualenv; install venv support with: sudo apt-get install -y python3-venv" >&2
        exit 1
    fi
fi
"$VENV/bin/python" -m pip install -q --disable-pip-version-check --upgrade pip
"$VENV/bin/python" -m pip install -q --disable-pip-version-check -e '.[test]'
echo "rigcal installed in $VENV"

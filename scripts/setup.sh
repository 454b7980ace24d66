#!/usr/bin/env bash
# Set up lasersurf on a fresh Debian/Ubuntu-like machine: system packages (libusb for open3d; with the
# test extra, Debian's chromium for the browser tests), then a venv.
# Usage: scripts/setup.sh VENV_DIR [EXTRAS]
set -euo pipefail
venv=${1:-.venv}
extras=${2:-test}

need_python() {
    python3 - <<'PY' || { echo "lasersurf needs Python >= 3.11 (found $(python3 --version 2>&1))" >&2; exit 1; }
import sys
sys.exit(0 if sys.version_info >= (3, 11) else 1)
PY
}

have_libusb() {
    ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0' && return 0
    for d in /lib /usr/lib /lib64 /usr/lib64 /usr/local/lib; do
        compgen -G "$d/**/libusb-1.0.so.0" >/dev/null 2>&1 && return 0
        ls "$d"/*/libusb-1.0.so.0 >/dev/null 2>&1 && return 0
        ls "$d"/libusb-1.0.so.0 >/dev/null 2>&1 && return 0
    done
    return 1
}

apt_updated=""
apt_install() {  # apt_install PACKAGE WHAT: install a Debian package as root or with password-less sudo
    if ! command -v apt-get >/dev/null 2>&1; then
        echo "error: $2 is missing and there is no apt-get; install $1 (or its equivalent) with your package manager" >&2
        exit 1
    fi
    if [ "$(id -u)" -eq 0 ]; then sudo=""
    elif command -v sudo >/dev/null 2>&1 && sudo -n true 2>/dev/null; then sudo="sudo"
    else
        echo "error: $2 is missing; run: sudo apt-get install $1" >&2
        exit 1
    fi
    [ -n "$apt_updated" ] || { $sudo apt-get update -qq; apt_updated=1; }
    DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq "$1" >/dev/null
}

ensure_libusb() {
    have_libusb && return 0
    echo "open3d needs the system library libusb-1.0 (Debian/Ubuntu package libusb-1.0-0); installing it" >&2
    apt_install libusb-1.0-0 libusb-1.0
    have_libusb || { echo "error: libusb-1.0 still not found after installing libusb-1.0-0" >&2; exit 1; }
}

ensure_chromium() {  # the browser tests drive Debian's chromium with Playwright (no browser download)
    [ -x /usr/bin/chromium ] && return 0
    echo "the browser tests need Debian's chromium (/usr/bin/chromium); installing it" >&2
    apt_install chromium chromium
    [ -x /usr/bin/chromium ] || { echo "error: /usr/bin/chromium still missing after installing chromium" >&2; exit 1; }
}

need_python
ensure_libusb
case ",$extras," in *,test,*) ensure_chromium ;; esac
if [ ! -x "$venv/bin/python" ]; then
    python3 -m venv "$venv"
fi
"$venv/bin/python" -m pip install -q --upgrade pip >/dev/null
"$venv/bin/python" -m pip install -q -e ".[$extras]"
"$venv/bin/python" -c "import open3d, cv2, serial, numpy, scipy" \
    || { echo "error: the installed packages do not import (see above)" >&2; exit 1; }

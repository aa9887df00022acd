#!/bin/sh
# Install (or update) uscal on a Debian-based board. Idempotent: run it again to update;
# an existing /etc/uscal/uscal.toml and the state in /var/lib/uscal are never touched.
#
#   sudo deploy/install.sh                 # from a checkout, onto this machine
#   deploy/install.sh --root DIR --no-apt --no-systemctl --source WHEEL --pip-args "..."
#                                          # into a throwaway root (what the tests do)
set -eu

here=$(cd "$(dirname "$0")" && pwd)
root=""
source="$here/.."
apt=1
systemctl=1
pip_args=""

while [ $# -gt 0 ]; do
    case "$1" in
        --root) root=$2; shift 2 ;;
        --source) source=$2; shift 2 ;;
        --pip-args) pip_args=$2; shift 2 ;;
        --no-apt) apt=0; shift ;;
        --no-systemctl) systemctl=0; shift ;;
        -h|--help) sed -n '2,9p' "$0"; exit 0 ;;
        *) echo "install.sh: unknown option $1 (see --help)" >&2; exit 2 ;;
    esac
done

say() { echo "uscal install: $*"; }

if [ "$apt" = 1 ]; then
    say "system packages"
    DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends \
        python3 python3-venv libusb-1.0-0 libsystemd-dev pkg-config gcc
fi

if [ -z "$root" ]; then
    if ! getent passwd uscal >/dev/null; then
        say "service user uscal"
        useradd --system --home-dir /var/lib/uscal --shell /usr/sbin/nologin uscal
    fi
    for group in dialout video plugdev; do
        getent group "$group" >/dev/null || groupadd --system "$group"
    done
fi

venv="$root/opt/uscal/venv"
if [ ! -x "$venv/bin/python" ]; then
    say "virtual environment $venv"
    python3 -m venv "$venv"
fi
say "uscal into $venv"
# shellcheck disable=SC2086  # pip_args is a list of options
"$venv/bin/pip" install --quiet $pip_args "$source[board]"
install -D -m 0644 "$here/../README.md" "$root/opt/uscal/README.md"

install -d -m 0755 "$root/etc/uscal"
for file in uscal.toml rig-geometry.toml; do
    target="$root/etc/uscal/$file"
    if [ -e "$target" ]; then
        say "keeping $target"
    else
        example="$here/$file"
        [ "$file" = uscal.toml ] && example="$here/uscal.example.toml"
        install -m 0640 "$example" "$target"
        say "wrote $target (edit it: camera serial, ports, PIN)"
    fi
done
install -d -m 0750 "$root/var/lib/uscal"
if [ -z "$root" ]; then
    chown uscal:uscal /var/lib/uscal
    chgrp uscal /etc/uscal/uscal.toml /etc/uscal/rig-geometry.toml
fi

install -D -m 0644 "$here/uscal.service" "$root/etc/systemd/system/uscal.service"
install -D -m 0644 "$here/99-uscal.rules" "$root/etc/udev/rules.d/99-uscal.rules"

if [ "$systemctl" = 1 ] && [ -z "$root" ]; then
    say "udev and systemd"
    udevadm control --reload
    udevadm trigger
    systemctl daemon-reload
    systemctl enable uscal.service
    systemctl restart uscal.service
fi
say "done"

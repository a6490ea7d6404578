#!/usr/bin/env bash
# Install companion.service, and the example /etc/companion/config.yaml and
# companion.env where none exist yet. Idempotent: the unit is ours and is
# replaced; the operator's config and environment file are never overwritten.
# Starts nothing unless --enable is given.
#
#   sudo scripts/install-service.sh [--prefix DIR] [--enable]
#   scripts/install-service.sh --destdir STAGE     (stage into STAGE, no root)
#
# --prefix DIR  the checkout whose .venv the service runs (default /opt/companion;
#               run scripts/setup.sh there first). Not under /home or /root:
#               the unit's ProtectHome=yes hides those from the service.
# --destdir D   install under D instead of / (packaging, tests); no systemctl.
# --enable      systemctl daemon-reload, then enable --now companion.service.
#
# The flight-log folder /var/log/companion and the state folder are made by
# systemd at each start (LogsDirectory=, StateDirectory=): with DynamicUser=yes
# their owner is the transient user, which only systemd knows.
set -euo pipefail

here="$(cd "$(dirname "$0")/.." && pwd)"
prefix=/opt/companion
destdir=
enable=0
while [ $# -gt 0 ]; do
    case "$1" in
        --prefix) prefix="${2:?--prefix needs a folder}"; shift 2 ;;
        --destdir) destdir="${2:?--destdir needs a folder}"; shift 2 ;;
        --enable) enable=1; shift ;;
        -h|--help) sed -n '2,18p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
        *) echo "install-service.sh: unknown argument $1" >&2; exit 2 ;;
    esac
done

prefix="$(realpath -m "$prefix")"
case "$prefix" in
    /home|/home/*|/root|/root/*|/run/user/*)
        echo "install-service.sh: $prefix is hidden from the service (ProtectHome=yes);" \
             "put the checkout in /opt/companion" >&2
        exit 1 ;;
esac
exe="$prefix/.venv/bin/companion"
if [ ! -x "$exe" ]; then
    echo "install-service.sh: $exe not found: run scripts/setup.sh in $prefix first" >&2
    exit 1
fi
if [ -z "$destdir" ] && [ "$(id -u)" -ne 0 ]; then
    echo "install-service.sh: run as root (or stage with --destdir)" >&2
    exit 1
fi

unit_dir="$destdir/etc/systemd/system"
conf_dir="$destdir/etc/companion"
install -d -m 0755 "$unit_dir" "$conf_dir"

# The unit, pointed at this prefix (the checked-in one names /opt/companion).
tmp="$(mktemp)"
trap 'rm -f "$tmp"' EXIT
sed -e "s|/opt/companion/|$prefix/|g" "$here/systemd/companion.service" >"$tmp"
if cmp -s "$tmp" "$unit_dir/companion.service"; then
    echo "unchanged $unit_dir/companion.service"
else
    install -m 0644 "$tmp" "$unit_dir/companion.service"
    echo "installed $unit_dir/companion.service (ExecStart $exe)"
fi

# Examples only where the operator has none. config.yaml is read by the
# service's transient user (world-readable); companion.env by systemd (root).
install_example() {
    local src="$1" dst="$2" mode="$3"
    if [ -e "$dst" ]; then
        echo "kept $dst"
    else
        install -m "$mode" "$src" "$dst"
        echo "installed example $dst"
    fi
}
install_example "$here/systemd/config.yaml" "$conf_dir/config.yaml" 0644
# The env file may hold the broker password: root's only (systemd reads it as root
# before dropping privileges). config.yaml, mission.yaml and a CA file must stay
# readable by the service's transient user (DynamicUser): 0644, no secrets.
install_example "$here/systemd/companion.env" "$conf_dir/companion.env" 0600
# An env file kept from an older install may still name COMPANION_MISSION, which the
# unit no longer passes: say so, or the kept mission silently stops being flown.
if grep -q '^COMPANION_MISSION=' "$conf_dir/companion.env" 2>/dev/null \
    && ! grep -q '^COMPANION_EXTRA_ARGS=.*--mission' "$conf_dir/companion.env"; then
    echo "warning: $conf_dir/companion.env sets COMPANION_MISSION, which the unit no" \
         "longer reads: add '--mission FILE' to COMPANION_EXTRA_ARGS, or configure" \
         "mqtt in config.yaml (README \"Running as a service\")" >&2
fi
if [ ! -e "$conf_dir/mission.yaml" ]; then
    echo "note: no $conf_dir/mission.yaml yet: put the site's mission there" \
         "(0644; or run missions over MQTT: README \"Running as a service\")"
fi

if [ -n "$destdir" ]; then
    exit 0  # staged: systemd on this machine is not ours to touch
fi
if [ -d /run/systemd/system ]; then
    systemctl daemon-reload
fi
if [ "$enable" -eq 1 ]; then
    systemctl enable --now companion.service
    echo "enabled and started companion.service (journalctl -u companion -f)"
else
    echo "not started: systemctl enable --now companion.service (or rerun with --enable)"
fi

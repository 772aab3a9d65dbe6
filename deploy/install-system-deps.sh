#!/usr/bin/env bash
# Installs the Debian packages microrig needs beyond PyPI:
#   gir1.2-aravis-0.8  Aravis (GigE Vision / USB3 Vision) through GObject introspection
#   aravis-tools       arv-fake-gv-camera-0.8, the fake GigE Vision camera the tests talk to
#   aravis-tools-cli   arv-tool-0.8, to list cameras on the rig
#   python3-gi         PyGObject for Debian's python3 (the venv is made from it)
#   python3-venv       to create .venv
#   socat              pty pairs for the serial emulators
# Safe to run again: it only installs what is missing. Needs root (or sudo) once.
# When another process holds the apt/dpkg lock (unattended-upgrades, a package manager window),
# each apt-get step is retried for up to APT_LOCK_WAIT seconds (default 60), then fails naming it.
set -euo pipefail
lock_wait="${APT_LOCK_WAIT:-60}"
retry_every="${APT_LOCK_RETRY:-5}"
pkgs=(gir1.2-aravis-0.8 aravis-tools aravis-tools-cli python3-gi python3-venv socat)
missing=()
for p in "${pkgs[@]}"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -eq 0 ]; then
    exit 0
fi
echo "install-system-deps: installing ${missing[*]}"
if [ "$(id -u)" -eq 0 ]; then
    SUDO=()
elif command -v sudo >/dev/null 2>&1; then
    SUDO=(sudo)
else
    echo "install-system-deps: need root to install: ${missing[*]}" >&2
    exit 1
fi

# Run apt-get "$@"; while it fails because of a held lock, retry until lock_wait has passed.
apt_get() {
    local start=$SECONDS err status
    err="$(mktemp)"
    while true; do
        status=0
        "${SUDO[@]}" env DEBIAN_FRONTEND=noninteractive apt-get "$@" 2>"$err" || status=$?
        cat "$err" >&2
        [ "$status" -eq 0 ] && { rm -f "$err"; return 0; }
        if ! grep -qiE 'could not get lock|unable to lock|unable to acquire the dpkg frontend lock' "$err"; then
            rm -f "$err"
            return "$status"
        fi
        if [ $((SECONDS - start)) -ge "$lock_wait" ]; then
            rm -f "$err"
            echo "install-system-deps: apt-get $1: the apt/dpkg lock is still held after ${lock_wait} s" \
                "by another process (unattended-upgrades? see: ps -C apt,apt-get,dpkg,unattended-upgr)." \
                "Wait for it to finish, then run this again (or set APT_LOCK_WAIT=seconds)." >&2
            return 1
        fi
        echo "install-system-deps: apt/dpkg lock held by another process; retrying in ${retry_every} s" >&2
        sleep "$retry_every"
    done
}
apt_get update -qq
apt_get install -y -qq --no-install-recommends "${missing[@]}"

#!/usr/bin/env bash
# Install microrig as a systemd service on the rig PC (Debian 12). Run as root from a checkout:
#
#     sudo deploy/install.sh            # system packages, user, venv, config, udev, unit
#     sudo deploy/install.sh --start    # ... and start it (after `microrig calibrate`)
#
# Never overwrites an existing config, credentials or udev rules file (the new version is put
# next to it as *.dist). DESTDIR=/some/dir stages every file there instead (no users, no udev
# reload, no systemctl: used by tests/deploy).
set -euo pipefail

here="$(cd "$(dirname "$0")" && pwd)"
repo="$(dirname "$here")"
prefix="${PREFIX:-/opt/microrig}"
destdir="${DESTDIR:-}"
python_sys="${PYTHON_SYS:-/usr/bin/python3}"
start=0
system_deps=1
venv=1
for arg in "$@"; do
    case "$arg" in
        --start) start=1 ;;
        --no-system-deps) system_deps=0 ;;
        --no-venv) venv=0 ;;
        *) echo "install.sh: unknown option $arg (expected --start, --no-system-deps, --no-venv)" >&2; exit 2 ;;
    esac
done
staged() { [ -n "$destdir" ]; }
if ! staged && [ "$(id -u)" -ne 0 ]; then
    echo "install.sh: run as root (or set DESTDIR to stage the files)" >&2
    exit 1
fi
say() { echo "install.sh: $*"; }

# Install $1 to $2 with mode $3; keep an existing $2 and write $2.dist instead.
install_keep() {
    local src="$1" dst="$destdir$2" mode="$3"
    install -d "$(dirname "$dst")"
    if [ -e "$dst" ]; then
        if ! cmp -s "$src" "$dst"; then
            install -m "$mode" "$src" "$dst.dist"
            say "kept $2 (new version in $2.dist)"
        fi
    else
        install -m "$mode" "$src" "$dst"
        say "installed $2"
    fi
}

group_owner() {  # chgrp to microrig when it exists (not when staging)
    staged || chgrp microrig "$@"
}

# 32 hex digits from Python's `secrets`; fails (and so stops the script) unless it got them.
random_password() {
    local pw
    if ! pw="$("$python_sys" -c 'import secrets; print(secrets.token_hex(16))')"; then
        echo "install.sh: cannot generate a password with $python_sys (set PYTHON_SYS)" >&2
        return 1
    fi
    if ! [[ "$pw" =~ ^[0-9a-f]{32}$ ]]; then
        echo "install.sh: $python_sys gave no usable password (got '${pw}')" >&2
        return 1
    fi
    echo "$pw"
}

if [ "$system_deps" = 1 ] && ! staged; then
    bash "$repo/deploy/install-system-deps.sh"
fi

# 1. the system user (sysusers.d, so it is recreated by systemd-sysusers on a new image)
install -D -m 0644 "$here/microrig.sysusers" "$destdir/usr/lib/sysusers.d/microrig.conf"
staged || systemd-sysusers /usr/lib/sysusers.d/microrig.conf

# 2. the code: a venv from Debian's Python with system site packages (Aravis via gi)
if [ "$venv" = 1 ]; then
    "$python_sys" -m venv --system-site-packages "$destdir$prefix/venv"
    "$destdir$prefix/venv/bin/python" -m pip install --quiet --upgrade pip
    "$destdir$prefix/venv/bin/python" -m pip install --quiet "$repo"
    say "installed microrig into $prefix/venv"
fi

# 2b. the numba cache, compiled as the service user into the unit's CacheDirectory and
# NUMBA_CACHE_DIR (deploy/microrig.service), so the first start is seconds, not minutes.
numba_cache=/var/cache/microrig/numba
if [ "$venv" = 1 ] && ! staged; then
    install -d -o microrig -g microrig -m 0750 /var/cache/microrig "$numba_cache"
    say "compiling the kernels into $numba_cache (microrig warmup; a few minutes on a fresh install)"
    runuser -u microrig -- env NUMBA_CACHE_DIR="$numba_cache" "$prefix/venv/bin/microrig" warmup
fi

# 3. configuration: /etc/microrig (root-owned, readable by the daemon's group only)
install -d -m 0750 "$destdir/etc/microrig" "$destdir/etc/microrig/zenoh"
group_owner "$destdir/etc/microrig" "$destdir/etc/microrig/zenoh"
install_keep "$here/microrig.toml" /etc/microrig/microrig.toml 0640
install_keep "$here/zenoh/daemon.json5" /etc/microrig/zenoh/daemon.json5 0640
install_keep "$here/zenoh/credentials.example" /etc/microrig/zenoh/credentials.example 0640
# The mutual-TLS alternative (certificates by deploy/zenoh/make-certs.sh /etc/microrig/zenoh/tls).
install_keep "$here/zenoh/daemon-mtls.json5" /etc/microrig/zenoh/daemon-mtls.json5 0640
install_keep "$here/zenoh/client-mtls.json5.example" /etc/microrig/zenoh/client-mtls.json5.example 0644
group_owner "$destdir/etc/microrig/microrig.toml" "$destdir/etc/microrig/zenoh/daemon.json5" \
    "$destdir/etc/microrig/zenoh/daemon-mtls.json5"
creds="$destdir/etc/microrig/zenoh/credentials"
if [ ! -e "$creds" ]; then
    # Python's `secrets` (no openssl needed). Each password is generated into a variable first:
    # a failed $(...) inside `echo` would not stop `set -e` and would write an empty password.
    viewer_pw="$(random_password)"
    operator_pw="$(random_password)"
    umask 077
    printf 'viewer:%s\noperator:%s\n' "$viewer_pw" "$operator_pw" > "$creds.new"
    umask 022
    chmod 0640 "$creds.new"
    group_owner "$creds.new"
    mv "$creds.new" "$creds"
    say "wrote /etc/microrig/zenoh/credentials with random passwords (give them to viewers/operators)"
fi

# 4. udev rules for stable device names
install_keep "$here/99-microrig.rules" /etc/udev/rules.d/99-microrig.rules 0644
if ! staged; then
    udevadm control --reload-rules && udevadm trigger || say "udev reload failed (no udevd?)"
fi

# 5. the unit
install -D -m 0644 "$here/microrig.service" "$destdir/etc/systemd/system/microrig.service"
if ! staged; then
    systemctl daemon-reload
    systemctl enable microrig.service
    if "$prefix/venv/bin/microrig" config check /etc/microrig/microrig.toml; then
        if [ "$start" = 1 ]; then
            systemctl restart microrig.service
            say "started; follow it with: journalctl -fu microrig"
        fi
    else
        say "fix /etc/microrig/microrig.toml (and run microrig calibrate) before starting"
    fi
fi
say "done"

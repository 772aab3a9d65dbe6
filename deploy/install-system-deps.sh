#!/usr/bin/env bash
# Installs the Debian packages microrig needs beyond PyPI:
#   gir1.2-aravis-0.8  Aravis (GigE Vision / USB3 Vision) through GObject introspection
#   aravis-tools       arv-fake-gv-camera-0.8, the fake GigE Vision camera the tests talk to
#   aravis-tools-cli   arv-tool-0.8, to list cameras on the rig
#   python3-gi         PyGObject for Debian's python3 (the venv is made from it)
#   python3-venv       to create .venv
#   socat              pty pairs for the serial emulators
# Safe to run again: it only installs what is missing. Needs root (or sudo) once.
set -euo pipefail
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
"${SUDO[@]}" env DEBIAN_FRONTEND=noninteractive apt-get update -qq
"${SUDO[@]}" env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${missing[@]}"

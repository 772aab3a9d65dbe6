#!/usr/bin/env bash
# Make the certificates for zenoh mutual TLS (daemon-mtls.json5, client-mtls.json5.example):
#     deploy/zenoh/make-certs.sh DIR [SERVER_NAME ...]
#
# Two issuing CAs, so that no client certificate can ever pass for the daemon:
#   DIR/server-ca.pem  issues the daemon's certificate only; clients trust it (their
#                      root_ca_certificate). Its key DIR/server-ca.key: keep it offline.
#   DIR/client-ca.pem  issues viewer and operator certificates only; the daemon trusts it
#                      (root_ca_certificate in daemon-mtls.json5). Key DIR/client-ca.key: offline.
#   DIR/server.{pem,key}    the daemon: extendedKeyUsage serverAuth only, subjectAltName
#                           localhost, 127.0.0.1, ::1 and each SERVER_NAME (the rig PC's host
#                           names / LAN addresses, which clients check: verify_name_on_connect).
#   DIR/viewer.{pem,key}, DIR/operator.{pem,key}
#                           clients: extendedKeyUsage clientAuth only, no subjectAltName; the
#                           common name is the ACL subject (cert_common_names).
# Existing files are kept. A DIR from the old single-CA layout (ca.pem, whose client
# certificates were also valid server certificates) is refused: move it aside. Needs openssl.
set -euo pipefail
dir="${1:?usage: make-certs.sh DIR [SERVER_NAME ...]}"
shift
days="${CERT_DAYS:-825}"
if [ -e "$dir/ca.pem" ]; then
    echo "make-certs.sh: $dir holds certificates of the old single-CA layout (ca.pem): its viewer and" \
        "operator certificates can impersonate the daemon. Move $dir aside and run again." >&2
    exit 1
fi
mkdir -p "$dir"
umask 077
cd "$dir"

new_key() { openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$1" 2>/dev/null; }

# $1: name of the CA files, $2: common name.
make_ca() {
    [ -e "$1.pem" ] && return 0
    new_key "$1.key"
    openssl req -x509 -new -key "$1.key" -out "$1.pem" -days "$days" -subj "/CN=$2" \
        -addext "basicConstraints=critical,CA:TRUE,pathlen:0" \
        -addext "keyUsage=critical,keyCertSign,cRLSign" 2>/dev/null
}

# $1: who, $2: issuing CA, $3: extension lines.
make_leaf() {
    [ -e "$1.pem" ] && return 0
    new_key "$1.key"
    openssl req -new -key "$1.key" -out "$1.csr" -subj "/CN=$1" 2>/dev/null
    printf '%s\n' "$3" > "$1.ext"
    openssl x509 -req -in "$1.csr" -CA "$2.pem" -CAkey "$2.key" -CAcreateserial -out "$1.pem" \
        -days "$days" -extfile "$1.ext" 2>/dev/null
    rm -f "$1.csr" "$1.ext"
}

make_ca server-ca "microrig server CA"
make_ca client-ca "microrig client CA"

san="DNS:localhost,IP:127.0.0.1,IP:::1"
for name in "$@"; do
    if [[ "$name" =~ ^[0-9.]+$ || "$name" == *:* ]]; then san="$san,IP:$name"; else san="$san,DNS:$name"; fi
done
leaf="basicConstraints=critical,CA:FALSE
keyUsage=critical,digitalSignature"
make_leaf server server-ca "$leaf
extendedKeyUsage=serverAuth
subjectAltName=$san"
for who in viewer operator; do
    make_leaf "$who" client-ca "$leaf
extendedKeyUsage=clientAuth"
done
chmod 0644 server-ca.pem client-ca.pem server.pem viewer.pem operator.pem
echo "make-certs.sh: certificates in $dir (the daemon gets server.* and client-ca.pem;" \
    "clients get viewer.* or operator.* and server-ca.pem)"

#!/usr/bin/env bash
# Make a private CA and the certificates for zenoh mutual TLS (daemon-mtls.json5):
#     deploy/zenoh/make-certs.sh DIR [SERVER_NAME ...]
# writes DIR/ca.pem (+ ca.key: keep it offline), DIR/server.{pem,key} for the daemon (valid for
# localhost, 127.0.0.1 and each SERVER_NAME: the rig PC's host names / LAN addresses), and
# DIR/viewer.{pem,key}, DIR/operator.{pem,key} for clients: the certificate's common name is
# the ACL subject (cert_common_names). Existing files are kept. Needs openssl.
set -euo pipefail
dir="${1:?usage: make-certs.sh DIR [SERVER_NAME ...]}"
shift
days="${CERT_DAYS:-825}"
mkdir -p "$dir"
umask 077
cd "$dir"
if [ ! -e ca.pem ]; then
    openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -keyout ca.key -out ca.pem \
        -days "$days" -subj "/CN=microrig CA" 2>/dev/null
fi
san="DNS:localhost,IP:127.0.0.1"
for name in "$@"; do
    if [[ "$name" =~ ^[0-9.]+$ || "$name" == *:* ]]; then san="$san,IP:$name"; else san="$san,DNS:$name"; fi
done
for who in server viewer operator; do
    [ -e "$who.pem" ] && continue
    openssl req -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -keyout "$who.key" -out "$who.csr" \
        -subj "/CN=$who" 2>/dev/null
    printf 'subjectAltName=%s\nbasicConstraints=CA:FALSE\nkeyUsage=digitalSignature\nextendedKeyUsage=serverAuth,clientAuth\n' \
        "$san" > "$who.ext"
    openssl x509 -req -in "$who.csr" -CA ca.pem -CAkey ca.key -CAcreateserial -out "$who.pem" \
        -days "$days" -extfile "$who.ext" 2>/dev/null
    rm -f "$who.csr" "$who.ext"
done
chmod 0644 ca.pem server.pem viewer.pem operator.pem
echo "make-certs.sh: certificates in $dir (give viewer.* / operator.* and ca.pem to the clients)"

#!/usr/bin/env bash
# Test certificates for the secure bus (configs/bus/secure.yaml): a certificate authority and one
# key + certificate per identity, signed by it, for Zenoh's TLS with client certificates (mTLS).
# The identity is the certificate's common name (CN), as the bus config's `acl` names it.
#
#   scripts/make-test-certs.sh [DIR] [NAME ...]     default: certs/  robot pipeline operator
#
# For tests and a lab's first steps only: the keys are unencrypted and valid for 10 years. A real
# deployment keeps its CA key offline and issues certificates per machine.
set -euo pipefail
dir=${1:-certs}
shift || true
names=("$@")
[ ${#names[@]} -gt 0 ] || names=(robot pipeline operator)
command -v openssl >/dev/null || { echo "make-test-certs: openssl is needed (Debian: apt-get install openssl)" >&2; exit 1; }
mkdir -p "$dir"
cd "$dir"
if [ ! -f ca.pem ]; then
  openssl req -x509 -newkey rsa:2048 -nodes -keyout ca.key -out ca.pem -days 3650 -subj "/CN=teleop-test-ca" 2>/dev/null
fi
for who in "${names[@]}"; do
  openssl req -newkey rsa:2048 -nodes -keyout "$who.key" -out "$who.csr" -subj "/CN=$who" 2>/dev/null
  printf 'subjectAltName=DNS:localhost,IP:127.0.0.1\nbasicConstraints=CA:FALSE\nkeyUsage=digitalSignature,keyEncipherment\nextendedKeyUsage=serverAuth,clientAuth\n' > "$who.ext"
  openssl x509 -req -in "$who.csr" -CA ca.pem -CAkey ca.key -CAcreateserial -out "$who.pem" -days 3650 \
    -extfile "$who.ext" 2>/dev/null
  rm -f "$who.csr" "$who.ext"
  echo "$dir/$who.pem (CN=$who)"
done

#!/usr/bin/env bash
# deploy/tls-certs.sh: a private CA and one server certificate for the run's gRPC TLS (rustls),
# made with openssl. The servers take server.pem + server.key (run.tls_cert_file,
# run.tls_key_file); the clients trust ca.pem (run.tls_ca_file).
#
#   deploy/tls-certs.sh OUT_DIR NAME...
#
# NAME: each DNS name or IP address the clients connect to (the certificate's subjectAltName),
# such as explore-replay.explore.svc.cluster.local or 10.231.7.11. Writes OUT_DIR/ca.pem,
# ca.key, server.pem, server.key (keys mode 600); valid 30 days. An existing OUT_DIR/ca.key is
# reused (so several server certificates can share one CA).
set -euo pipefail
die() { echo "tls-certs.sh: $*" >&2; exit 2; }
[ $# -ge 2 ] || die "usage: deploy/tls-certs.sh OUT_DIR NAME... (see the header)"
command -v openssl >/dev/null || die "openssl is not on PATH"
out=$1; shift
mkdir -p "$out"
umask 077
san=""
for name in "$@"; do
  if [[ "$name" =~ ^[0-9.]+$ || "$name" == *:* ]]; then entry="IP:$name"; else entry="DNS:$name"; fi
  san="${san:+$san,}$entry"
done
if [ ! -f "$out/ca.key" ]; then
  openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -keyout "$out/ca.key" \
    -out "$out/ca.pem" -days 30 -subj "/CN=explore run CA" 2>/dev/null
fi
openssl req -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -keyout "$out/server.key" \
  -out "$out/server.csr" -subj "/CN=$1" 2>/dev/null
ext=$(mktemp)
trap 'rm -f "$ext"' EXIT
printf 'subjectAltName=%s\nbasicConstraints=critical,CA:FALSE\nkeyUsage=critical,digitalSignature\nextendedKeyUsage=serverAuth\n' "$san" >"$ext"
openssl x509 -req -in "$out/server.csr" -CA "$out/ca.pem" -CAkey "$out/ca.key" -CAcreateserial \
  -out "$out/server.pem" -days 30 -extfile "$ext" 2>/dev/null
rm -f "$out/server.csr" "$out/ca.srl"
chmod 644 "$out/ca.pem" "$out/server.pem"
echo "tls-certs.sh: $out/ca.pem (clients: run.tls_ca_file), $out/server.pem + server.key (servers), for $san"

#!/usr/bin/env bash
# Certificates for the links between hosts of one OPG run (opg-bridge, QUIC with mutual TLS):
# a CA of the run, and for each host a folder to hand to that host as `opg-launch --tls-dir`,
# holding
# ca.pem (the run's CA), host.pem (its certificate, signed by the CA, good for both ends of a
# TLS link) and host.key (its private key, readable by its owner only).
#
# Usage: ops/tls/make-certs.sh OUT_DIR HOST[=SAN[,SAN...]] ...
#   e.g. ops/tls/make-certs.sh certs learner=IP:10.0.0.1,DNS:learner.cluster node-1 node-2
# The learner host's certificate must name the address the actor hosts connect to (an IP or
# DNS subject alternative name); an actor host's needs none (its name is its common name).
# Re-running adds hosts under the same CA; the CA's own key stays in OUT_DIR/ca/ — keep it
# off the hosts.
set -euo pipefail
if [ $# -lt 2 ]; then
    sed -n '2,12p' "$0" | sed 's/^# \{0,1\}//' >&2
    exit 2
fi
out="$1"; shift
command -v openssl >/dev/null || { echo "make-certs: openssl is needed" >&2; exit 1; }
umask 077
mkdir -p "$out/ca"
ca_key="$out/ca/ca.key"
ca_pem="$out/ca/ca.pem"
if [ ! -f "$ca_key" ]; then
    openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$ca_key" 2>/dev/null
    openssl req -x509 -new -key "$ca_key" -sha256 -days 825 -subj "/CN=opg-run-ca" \
        -addext "basicConstraints=critical,CA:TRUE" \
        -addext "keyUsage=critical,keyCertSign,cRLSign" -out "$ca_pem"
fi
for spec in "$@"; do
    host="${spec%%=*}"
    sans=""
    [ "$spec" != "$host" ] && sans="${spec#*=}"
    if ! [[ "$host" =~ ^[A-Za-z0-9_][A-Za-z0-9._-]{0,62}$ ]]; then
        echo "make-certs: \`$host\` is not a host name (letters, digits, . _ -; at most 63)" >&2
        exit 2
    fi
    dir="$out/$host"
    mkdir -p "$dir"
    ext="$(mktemp)"
    {
        echo "basicConstraints=critical,CA:FALSE"
        echo "keyUsage=critical,digitalSignature,keyEncipherment"
        echo "extendedKeyUsage=serverAuth,clientAuth"
        echo "subjectAltName=DNS:$host${sans:+,$sans}"
    } > "$ext"
    openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$dir/host.key" 2>/dev/null
    openssl req -new -key "$dir/host.key" -subj "/CN=$host" -out "$dir/host.csr"
    openssl x509 -req -in "$dir/host.csr" -CA "$ca_pem" -CAkey "$ca_key" -CAcreateserial \
        -days 825 -sha256 -extfile "$ext" -out "$dir/host.pem" 2>/dev/null
    rm -f "$dir/host.csr" "$ext"
    cp "$ca_pem" "$dir/ca.pem"
    chmod 600 "$dir/host.key"
    chmod 644 "$dir/host.pem" "$dir/ca.pem"
    echo "make-certs: $dir (CN=$host${sans:+, $sans})"
done

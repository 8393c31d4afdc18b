#!/usr/bin/env bash
# Generate a TEST certificate authority and the three certificates the zenoh TLS configs use:
#
#   ca.pem / ca.key                  the certificate authority (keep ca.key off the wheelchair)
#   router.pem / router.key          the zenoh router on the wheelchair (CN s2p2-router)
#   planner.pem / planner.key        s2p2-edge serve                   (CN s2p2-planner)
#   controller.pem / controller.key  the motion controller             (CN s2p2-controller)
#
# The router's access control (router-tls.json5) tells the planner and the controller apart by these
# common names, so keep them unless you change the ACL too. Keys are ECDSA P-256 in PKCS#8 PEM, which
# zenoh's TLS link (rustls) reads. The router certificate names DNS:s2p2-router, DNS:localhost and
# IP:127.0.0.1 as subject alternative names (clients verify the name they connect to); add more with
# --router-san, e.g. --router-san IP:192.168.1.10 --router-san DNS:wheelchair.local.
#
# For a fleet, issue certificates from your own PKI instead; this script is for bench tests and CI.
#
# Usage: make-certs.sh [--days N] [--router-san SAN]... [--force] OUT_DIR
# Exit codes: 0 done, 1 openssl failed, 2 usage error (or OUT_DIR already holds certificates and no --force).
set -euo pipefail

usage() {
    sed -n '2,/^set -euo/p' "$0" | sed -e '$d' -e 's/^# \{0,1\}//'
}

days=825
force=0
out=""
router_sans=("DNS:s2p2-router" "DNS:localhost" "IP:127.0.0.1")

while [ $# -gt 0 ]; do
    case "$1" in
        -h|--help) usage; exit 0 ;;
        --days) [ $# -ge 2 ] || { echo "make-certs.sh: --days needs a value" >&2; exit 2; }
                days="$2"; shift 2 ;;
        --router-san) [ $# -ge 2 ] || { echo "make-certs.sh: --router-san needs a value" >&2; exit 2; }
                      router_sans+=("$2"); shift 2 ;;
        --force) force=1; shift ;;
        -*) echo "make-certs.sh: unknown option $1 (see --help)" >&2; exit 2 ;;
        *) [ -z "$out" ] || { echo "make-certs.sh: one OUT_DIR only" >&2; exit 2; }
           out="$1"; shift ;;
    esac
done
[ -n "$out" ] || { echo "make-certs.sh: OUT_DIR is missing (see --help)" >&2; exit 2; }
case "$days" in ''|*[!0-9]*) echo "make-certs.sh: --days must be a number of days, got '$days'" >&2; exit 2 ;; esac
command -v openssl >/dev/null || { echo "make-certs.sh: openssl is not installed (apt-get install openssl)" >&2; exit 1; }

if [ -e "$out/ca.pem" ] && [ "$force" -eq 0 ]; then
    echo "make-certs.sh: $out already holds a CA (ca.pem); pass --force to replace every certificate" >&2
    exit 2
fi
mkdir -p "$out"
umask 077   # private keys readable by their owner only

new_key() {
    openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$1" 2>/dev/null
}

# The CA: self-signed, allowed to sign certificates and nothing else.
new_key "$out/ca.key"
openssl req -x509 -new -key "$out/ca.key" -sha256 -days "$days" -subj "/O=s2p2-edge/CN=s2p2-edge test CA" \
    -addext "basicConstraints=critical,CA:TRUE,pathlen:0" \
    -addext "keyUsage=critical,keyCertSign,cRLSign" \
    -addext "subjectKeyIdentifier=hash" \
    -out "$out/ca.pem"

# issue NAME CN SAN,SAN,...: a leaf certificate usable as TLS server and client (zenoh links are both).
issue() {
    local name="$1" cn="$2" sans="$3" ext
    ext="$(mktemp)"
    # shellcheck disable=SC2064  # expand $ext now: the trap must remove this very file
    trap "rm -f '$ext'" RETURN
    printf '%s\n' \
        "basicConstraints=critical,CA:FALSE" \
        "keyUsage=critical,digitalSignature,keyEncipherment" \
        "extendedKeyUsage=serverAuth,clientAuth" \
        "subjectAltName=$sans" \
        "authorityKeyIdentifier=keyid" \
        "subjectKeyIdentifier=hash" >"$ext"
    new_key "$out/$name.key"
    openssl req -new -key "$out/$name.key" -subj "/O=s2p2-edge/CN=$cn" -out "$out/$name.csr"
    openssl x509 -req -in "$out/$name.csr" -CA "$out/ca.pem" -CAkey "$out/ca.key" -CAcreateserial \
        -sha256 -days "$days" -extfile "$ext" -out "$out/$name.pem" 2>/dev/null
    rm -f "$out/$name.csr"
    openssl verify -CAfile "$out/ca.pem" "$out/$name.pem" >/dev/null
}

router_san_list="$(IFS=,; echo "${router_sans[*]}")"
issue router s2p2-router "$router_san_list"
issue planner s2p2-planner "DNS:s2p2-planner"
issue controller s2p2-controller "DNS:s2p2-controller"
rm -f "$out/ca.srl"
chmod 0644 "$out"/*.pem

echo "make-certs.sh: wrote ca, router, planner and controller certificates and keys to $out"

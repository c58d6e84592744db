#!/bin/sh
# Certificates for deploy/zenoh/router.json5 (mutual TLS, access control by common name), made by openssl:
#
#   deploy/zenoh/make-certs.sh DIR [NAME ...]
#
# DIR gets ca.key / ca.pem (a new CA, unless DIR already holds one), router.key / router.pem (subjectAltName:
# each NAME, an IP address or a DNS name the services connect to; default "router localhost 127.0.0.1") and
# <identity>.key / <identity>.pem for perception, memory, planner, executor, robot, observer and operator
# (CN = the identity, extendedKeyUsage clientAuth). P-256 keys, valid OCC4M_CERT_DAYS days (default 365).
# Keep ca.key off the hosts: each gets ca.pem and its own key pair (deploy/zenoh/compose.secure.yaml).
set -eu
dir=${1:?usage: make-certs.sh DIR [NAME ...]}
shift
[ $# -gt 0 ] || set -- router localhost 127.0.0.1
days=${OCC4M_CERT_DAYS:-365}
mkdir -p "$dir"
cd "$dir"
umask 077
key="-newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes"
if [ ! -f ca.pem ]; then
  # shellcheck disable=SC2086
  openssl req -x509 $key -keyout ca.key -out ca.pem -days "$days" -subj /CN=occ4m-ca 2>/dev/null
fi
sign() {  # sign NAME CN EXTENSIONS
  # shellcheck disable=SC2086
  openssl req $key -keyout "$1.key" -out "$1.csr" -subj "/CN=$2" 2>/dev/null
  printf '%s\n' "$3" > "$1.cnf"
  openssl x509 -req -in "$1.csr" -CA ca.pem -CAkey ca.key -CAcreateserial -out "$1.pem" -days "$days" \
    -extfile "$1.cnf" 2>/dev/null
  rm -f "$1.csr" "$1.cnf"
}
san=""
for name in "$@"; do
  case $name in
    *[!0-9.]*) san="$san,DNS:$name" ;;
    *) san="$san,IP:$name" ;;
  esac
done
sign router "$1" "subjectAltName=${san#,}"
for id in perception memory planner executor robot observer operator; do
  sign "$id" "$id" "extendedKeyUsage=clientAuth"
done
chmod 644 ./*.pem
echo "certificates in $(pwd): ca.pem, router.pem ($*), one per identity"

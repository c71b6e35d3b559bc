#!/bin/sh
# Certificates for the offboard link (deploy/zenoh/robot-offboard.json5, deploy/zenoh/offboard.json5):
# a CA of this robot's own, the robot router's certificate, the offboard machine's client
# certificate and a monitoring laptop's, whose common names (hilo-offboard, hilo-monitor) are what the
# router's access control recognises.
#   deploy/tls/make_certs.sh DIR ROBOT_NAME_OR_IP...
# writes DIR/ca.pem, DIR/router.{pem,key}, DIR/offboard.{pem,key}, DIR/monitor.{pem,key}. Keep DIR
# out of git (var/ is ignored); copy ca.pem + offboard.* to the offboard machine only, ca.pem +
# monitor.* to the laptop only. Keys are ECDSA P-256.
set -eu
[ $# -ge 2 ] || { echo "usage: $0 DIR ROBOT_NAME_OR_IP..." >&2; exit 2; }
dir=$1
shift
mkdir -p "$dir"
san=""
for h in "$@"; do
  case $h in
    *:*) san="${san:+$san,}IP:$h" ;;  # IPv6
    *[!0-9.]*) san="${san:+$san,}DNS:$h" ;;
    *) san="${san:+$san,}IP:$h" ;;
  esac
done
key() { openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$1" 2>/dev/null; }
key "$dir/ca.key"
openssl req -x509 -new -key "$dir/ca.key" -subj "/CN=hilo-ca" -days 3650 -out "$dir/ca.pem" \
  -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign"
sign() {  # NAME CN EXTENSIONS
  key "$dir/$1.key"
  openssl req -new -key "$dir/$1.key" -subj "/CN=$2" -out "$dir/$1.csr"
  printf '%s\n' "$3" > "$dir/$1.ext"
  openssl x509 -req -in "$dir/$1.csr" -CA "$dir/ca.pem" -CAkey "$dir/ca.key" -CAcreateserial \
    -days 825 -extfile "$dir/$1.ext" -out "$dir/$1.pem" 2>/dev/null
  rm -f "$dir/$1.csr" "$dir/$1.ext"
}
sign router "$1" "subjectAltName=$san
extendedKeyUsage=serverAuth"
sign offboard hilo-offboard "extendedKeyUsage=clientAuth"
sign monitor hilo-monitor "extendedKeyUsage=clientAuth"
chmod 600 "$dir"/*.key
echo "wrote $dir/ca.pem, $dir/router.pem, $dir/router.key, $dir/offboard.{pem,key}, $dir/monitor.{pem,key}"

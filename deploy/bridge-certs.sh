#!/usr/bin/env bash
# Certificates for the Zenoh bridge's mutual TLS (services/bridge/README.md), with openssl:
# a CA of your own, then one certificate per host, signed by it, for the names or addresses
# its peer dials (each valid for listening and connecting).
#   deploy/bridge-certs.sh DIR NAME=ADDRESS[,ADDRESS...]...
#   e.g. deploy/bridge-certs.sh certs camera=192.168.1.10 workers=192.168.1.20,gpu-box.lan
# DIR gets ca.pem (give it to every host), ca.key (keep it off the hosts: it signs new
# members) and NAME.pem / NAME.key per host. An existing CA in DIR is reused.
set -euo pipefail
[ $# -ge 2 ] || { sed -n '2,9p' "$0" | sed 's/^# \{0,1\}//'; exit 2; }
dir=$1
shift
mkdir -p "$dir"
umask 077
ec=(-newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes)
if [ ! -f "$dir/ca.pem" ]; then
  openssl req -x509 "${ec[@]}" -keyout "$dir/ca.key" -out "$dir/ca.pem" -days 3650 \
    -subj "/CN=posepipe bridge CA" \
    -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" \
    2>/dev/null
fi
for host in "$@"; do
  name=${host%%=*}
  addrs=${host#*=}
  [ "$name" != "$host" ] && [ -n "$name" ] && [ -n "$addrs" ] || {
    echo "bridge-certs: '$host' is not NAME=ADDRESS[,ADDRESS...]" >&2; exit 2; }
  san=""
  IFS=',' read -ra list <<< "$addrs"
  for a in "${list[@]}"; do
    if [[ $a =~ ^[0-9.]+$ || $a == *:* ]]; then san+="IP:$a,"; else san+="DNS:$a,"; fi
  done
  openssl req "${ec[@]}" -keyout "$dir/$name.key" -out "$dir/$name.csr" -subj "/CN=$name" 2>/dev/null
  openssl x509 -req -in "$dir/$name.csr" -CA "$dir/ca.pem" -CAkey "$dir/ca.key" -CAcreateserial \
    -out "$dir/$name.pem" -days 825 -extfile <(printf '%s\n' \
      "subjectAltName=${san%,}" "basicConstraints=CA:FALSE" "keyUsage=critical,digitalSignature" \
      "extendedKeyUsage=serverAuth,clientAuth") 2>/dev/null
  rm -f "$dir/$name.csr"
  echo "$dir/$name.pem, $dir/$name.key: $name (${san%,})"
done

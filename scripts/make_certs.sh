#!/usr/bin/env bash
# A local test CA, a router certificate, one client certificate and one password per service, for the secured
# deployment (deploy/compose.secure.yaml, docs/deployment.md). For tests and lab setups only: the CA key is left
# next to the certificates. Never commit the output folder.
#
#   scripts/make_certs.sh OUT_DIR [NAME ...]      # NAME defaults to: sim perception graph planner launcher bus-tool
#
# OUT_DIR gets:
#   ca.pem ca.key                  the test CA (root_ca_certificate of every session)
#   router.pem router.key          router certificate, SAN router, localhost, 127.0.0.1, ::1 (+ $SCOUT_ROUTER_SAN)
#   NAME.pem NAME.key              client certificate of one service, CN=NAME (mTLS)
#   users.txt                      the router's user/password dictionary, one "NAME:PASSWORD" per line
#   NAME.env                       SCOUT_BUS__USER / SCOUT_BUS__PASSWORD of one service (compose env_file)
# Existing files are kept, so re-running adds missing names without invalidating issued certificates.
set -euo pipefail

if [[ $# -lt 1 || "$1" == -* ]]; then
  sed -n '2,16p' "$0" | sed 's/^# \{0,1\}//'
  exit 2
fi
out="$1"; shift
names=("$@")
[[ ${#names[@]} -gt 0 ]] || names=(sim perception graph planner launcher bus-tool)
days="${SCOUT_CERT_DAYS:-30}"
mkdir -p "$out"
umask 077
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT

newkey() { openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$1" 2>/dev/null; }

if [[ ! -s "$out/ca.pem" ]]; then
  newkey "$out/ca.key"
  openssl req -x509 -new -key "$out/ca.key" -sha256 -days "$days" -subj "/CN=SCOUT test CA" \
    -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" \
    -out "$out/ca.pem" 2>/dev/null
fi

# sign NAME SAN EKU
sign() {
  local name="$1" san="$2" eku="$3"
  [[ -s "$out/$name.pem" ]] && return 0
  newkey "$out/$name.key"
  openssl req -new -key "$out/$name.key" -subj "/CN=$name" -out "$tmp/$name.csr" 2>/dev/null
  printf 'basicConstraints=critical,CA:FALSE\nkeyUsage=critical,digitalSignature\nextendedKeyUsage=%s\nsubjectAltName=%s\n' \
    "$eku" "$san" > "$tmp/$name.ext"
  openssl x509 -req -in "$tmp/$name.csr" -CA "$out/ca.pem" -CAkey "$out/ca.key" -CAcreateserial \
    -days "$days" -sha256 -extfile "$tmp/$name.ext" -out "$out/$name.pem" 2>/dev/null
}

router_san="DNS:router,DNS:localhost,IP:127.0.0.1,IP:::1${SCOUT_ROUTER_SAN:+,$SCOUT_ROUTER_SAN}"
sign router "$router_san" "serverAuth,clientAuth"

touch "$out/users.txt"
for name in "${names[@]}"; do
  [[ "$name" =~ ^[A-Za-z0-9_-]+$ ]] || { echo "make_certs: bad name $name" >&2; exit 2; }
  sign "$name" "DNS:$name" "clientAuth"
  if ! grep -q "^$name:" "$out/users.txt"; then
    password="$(openssl rand -hex 16)"
    echo "$name:$password" >> "$out/users.txt"
    printf 'SCOUT_BUS__USER=%s\nSCOUT_BUS__PASSWORD=%s\n' "$name" "$password" > "$out/$name.env"
  fi
done
# Certificates are public; keys, passwords and the dictionary stay 0600 (containers run as root and mount the
# folder read-only).
chmod 644 "$out"/*.pem
echo "make_certs: wrote CA, router and ${#names[@]} client certificates and passwords to $out"

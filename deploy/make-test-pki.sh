#!/usr/bin/env bash
# A TEST certificate authority for a wildfix site: a CA, the router's certificate and one
# client certificate per drone/worker/coordinator/operator name (CN=<name>, the name the
# router's access control knows it by). FOR TESTS AND LABS ONLY: the CA key lies unprotected
# next to the certificates. Real sites: see docs/SECURITY.md ("PKI").
#
#   deploy/make-test-pki.sh DIR NAME...
#   ROUTER_HOSTS=edge-site.example,10.8.0.1 deploy/make-test-pki.sh /etc/wildfix/pki d1 d2 w1 w2 coord op
#
# Writes DIR/ca.{crt,key}, DIR/router.{crt,key} (extendedKeyUsage serverAuth only; SAN:
# localhost, 127.0.0.1 and each of ROUTER_HOSTS, default wildfix-router) and
# DIR/<name>.{crt,key} (clientAuth only, no SAN: a client's certificate cannot stand in for
# the router's). Names reserved for the router or this host (ca, router, localhost, the first
# label of each ROUTER_HOSTS name, numbers) are refused, in any case. Idempotent: files that
# exist, chain to DIR/ca.crt, have these usages and are valid for another day are kept (the
# router's also only while its SAN is unchanged). Prints what it made or kept.
set -euo pipefail

if [ $# -lt 1 ]; then
    echo "usage: $0 DIR NAME..." >&2
    exit 2
fi
dir="$1"
shift
days="${PKI_DAYS:-365}"
router_hosts="${ROUTER_HOSTS:-wildfix-router}"

IFS=',' read -ra hosts <<< "$router_hosts"
is_ip() { [[ "$1" =~ ^[0-9.]+$ || "$1" == *:* ]]; }
# The same rules as `edge-server site-config` (edge-server/src/site.rs, Roster::validate).
reserved=(ca router localhost)
for h in "${hosts[@]}"; do
    [ -n "$h" ] && ! is_ip "$h" && reserved+=("${h%%.*}")
done
for name in "$@"; do
    # The same rule as drone and worker ids: the name is also a Zenoh key chunk.
    if ! [[ "$name" =~ ^[A-Za-z0-9_-]{1,32}$ ]]; then
        echo "invalid name '$name': 1-32 of A-Z a-z 0-9 _ -" >&2
        exit 2
    fi
    for r in "${reserved[@]}"; do
        if [ "${name,,}" = "${r,,}" ]; then
            echo "'$name' is reserved: it names the PKI's own files, this host or the router" >&2
            exit 2
        fi
    done
    if [[ "${name,,}" =~ ^([0-9]+|0x[0-9a-f]*)$ ]]; then
        echo "'$name' is reserved: resolvers read it as an IPv4 address" >&2
        exit 2
    fi
done

umask 077
mkdir -p "$dir"
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT

fresh() { # fresh CERT USAGE: exists, signed by our CA, has exactly this extended key usage
    # (as openssl prints it), valid for at least another day
    [ -s "$1" ] && [ -s "${1%.crt}.key" ] \
        && openssl verify -CAfile "$dir/ca.crt" "$1" > /dev/null 2>&1 \
        && [ "$(openssl x509 -in "$1" -noout -ext extendedKeyUsage 2> /dev/null | sed 1d | tr -d ' ')" = "$2" ] \
        && openssl x509 -in "$1" -noout -checkend 86400 > /dev/null 2>&1
}

if [ -s "$dir/ca.crt" ] && [ -s "$dir/ca.key" ] \
    && openssl x509 -in "$dir/ca.crt" -noout -checkend 86400 > /dev/null 2>&1; then
    echo "kept   $dir/ca.crt"
else
    openssl req -x509 -new -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes \
        -keyout "$dir/ca.key" -out "$dir/ca.crt" -days "$((days * 2))" \
        -subj "/O=wildfix test PKI/CN=wildfix test CA" \
        -addext "basicConstraints=critical,CA:TRUE" \
        -addext "keyUsage=critical,keyCertSign,cRLSign" 2> /dev/null
    # A new CA invalidates every certificate signed by the old one.
    echo "made   $dir/ca.crt (new CA: all certificates below are re-issued)"
fi

issue() { # issue NAME EXTENSIONS
    local name="$1" ext="$2"
    openssl req -new -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes \
        -keyout "$dir/$name.key" -out "$tmp/$name.csr" \
        -subj "/O=wildfix test PKI/CN=$name" 2> /dev/null
    printf '%s\n' "$ext" > "$tmp/$name.ext"
    openssl x509 -req -in "$tmp/$name.csr" -CA "$dir/ca.crt" -CAkey "$dir/ca.key" \
        -CAcreateserial -CAserial "$tmp/ca.srl" -days "$days" -sha256 \
        -extfile "$tmp/$name.ext" -out "$dir/$name.crt" 2> /dev/null
    chmod 600 "$dir/$name.key"
    chmod 644 "$dir/$name.crt"
}

san="DNS:localhost,IP:127.0.0.1"
for h in "${hosts[@]}"; do
    [ -z "$h" ] && continue
    if is_ip "$h"; then san+=",IP:$h"; else san+=",DNS:$h"; fi
done
if fresh "$dir/router.crt" TLSWebServerAuthentication \
    && openssl x509 -in "$dir/router.crt" -noout -ext subjectAltName 2> /dev/null \
        | tr -d ' ' | grep -qxF "$(echo "$san" | sed 's/IP:/IPAddress:/g')"; then
    echo "kept   $dir/router.crt"
else
    # serverAuth only: the router accepts links, it opens none.
    issue router "basicConstraints=CA:FALSE
keyUsage=critical,digitalSignature
extendedKeyUsage=serverAuth
subjectAltName=$san"
    echo "made   $dir/router.crt (CN=router, $san)"
fi

for name in "$@"; do
    if fresh "$dir/$name.crt" TLSWebClientAuthentication; then
        echo "kept   $dir/$name.crt"
        continue
    fi
    # clientAuth only and no SAN: clients refuse it as a router's (TLS server's) certificate.
    issue "$name" "basicConstraints=CA:FALSE
keyUsage=critical,digitalSignature
extendedKeyUsage=clientAuth"
    echo "made   $dir/$name.crt (CN=$name)"
done
chmod 644 "$dir/ca.crt"
echo "test PKI in $dir: NOT for production (the CA key is $dir/ca.key, unprotected)"

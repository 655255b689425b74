#!/usr/bin/env bash
# Make a certificate authority and the certificates of a flexmlfd fleet with openssl.
#
#   deploy/zenoh/make-certs.sh DIR SPEC...
#
# SPEC is either
#   NAME=SAN   a router certificate: common name NAME, subjectAltName SAN, the address(es)
#              the clients dial, e.g. router=IP:10.0.0.1,DNS:router.lan (TLS checks it)
#   NAME       a client certificate with common name NAME; with mutual TLS the router's
#              access control identifies the client by it (robot-A, hub-hub, world, viewer:
#              `python -m deploy.acl SCENARIO --names` prints a scenario's names)
#
# The CA (DIR/ca.pem, DIR/ca.key) is made on first use and reused afterwards, so another
# router or robot can be added later. Keep ca.key off the fleet's machines: each host
# needs only ca.pem and its own NAME.pem and NAME.key. DAYS (default 365) sets validity.
# Example (docs/deploy.md):
#   deploy/zenoh/make-certs.sh certs router=IP:192.168.1.10 $(python -m deploy.acl \
#       world_sim/tasks/ballsort/scenarios/task1.toml --names)
set -euo pipefail

if [ $# -lt 2 ]; then
    sed -n '2,18p' "$0" | sed 's/^# \{0,1\}//'
    exit 2
fi
dir=$1
shift
days=${DAYS:-365}
mkdir -p "$dir"
umask 077

if [ ! -f "$dir/ca.pem" ]; then
    openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes \
        -keyout "$dir/ca.key" -out "$dir/ca.pem" -days "$days" -subj "/CN=flexmlfd CA" \
        -addext "basicConstraints=critical,CA:TRUE" \
        -addext "keyUsage=critical,keyCertSign,cRLSign" 2>/dev/null
    echo "made CA $dir/ca.pem"
fi

for spec in "$@"; do
    name=${spec%%=*}
    if ! [[ $name =~ ^[A-Za-z0-9_-]{1,64}$ ]]; then
        echo "make-certs.sh: bad name '$name' (1-64 of A-Z a-z 0-9 _ -)" >&2
        exit 2
    fi
    ext="$dir/$name.ext"
    {
        echo "basicConstraints=critical,CA:FALSE"
        echo "keyUsage=critical,digitalSignature,keyEncipherment"
        if [ "$spec" != "$name" ]; then
            # a router: a TLS server (and a client of the other routers of a mesh)
            echo "extendedKeyUsage=serverAuth,clientAuth"
            echo "subjectAltName=${spec#*=}"
        else
            echo "extendedKeyUsage=clientAuth"
        fi
    } >"$ext"
    openssl req -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes \
        -keyout "$dir/$name.key" -out "$dir/$name.csr" -subj "/CN=$name" 2>/dev/null
    openssl x509 -req -in "$dir/$name.csr" -CA "$dir/ca.pem" -CAkey "$dir/ca.key" \
        -CAcreateserial -out "$dir/$name.pem" -days "$days" -extfile "$ext" 2>/dev/null
    rm -f "$dir/$name.csr" "$ext"
    chmod 644 "$dir/$name.pem"
    echo "made $dir/$name.pem ($([ "$spec" != "$name" ] && echo "router, ${spec#*=}" || echo client))"
done
chmod 644 "$dir/ca.pem"

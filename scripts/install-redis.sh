#!/usr/bin/env bash
# Installs redis-server and redis-cli (Debian's redis 7.0 packages) into the project,
# .deps/redis/, for the distributed-RL tests and docs: downloads the .deb files of
# redis-server, redis-tools and the two libraries they link (liblzf1, libjemalloc2) with
# `apt-get download` (no root needed) and unpacks them with `dpkg -x`. A redis-server already
# on PATH (7.0 or newer) is used instead. Safe to run again. Prints the binary it settled on.
# The TLS test also needs the `openssl` tool for its certificates: if it is not on PATH, it
# is unpacked the same way into .deps/openssl/.
set -euo pipefail
cd "$(dirname "$0")/.."

if ! command -v openssl >/dev/null 2>&1 && [ ! -x .deps/openssl/bin/openssl ] && command -v apt-get >/dev/null 2>&1; then
    echo "install-redis: downloading Debian's openssl (the TLS test makes its certificates with it) into .deps/openssl"
    owork=$(mktemp -d)
    (cd "$owork" && apt-get download openssl >apt.log 2>&1) || { [ "$(id -u)" = 0 ] && apt-get update -qq >/dev/null 2>&1; (cd "$owork" && apt-get download openssl >apt.log 2>&1); } || { cat "$owork/apt.log" >&2; exit 1; }
    rm -rf .deps/openssl && mkdir -p .deps/openssl/bin
    dpkg -x "$owork"/openssl_*.deb .deps/openssl/root
    ln -sf ../root/usr/bin/openssl .deps/openssl/bin/openssl
    rm -rf "$owork"
fi

DEST=.deps/redis
if [ -x "$DEST/bin/redis-server" ] && "$DEST/bin/redis-server" --version >/dev/null 2>&1; then
    echo "install-redis: $("$DEST/bin/redis-server" --version | cut -d' ' -f1-3) in $DEST"
    exit 0
fi
if command -v redis-server >/dev/null 2>&1 && command -v redis-cli >/dev/null 2>&1; then
    major=$(redis-server --version | sed -n 's/.*v=\([0-9]*\)\..*/\1/p')
    if [ "${major:-0}" -ge 7 ]; then
        mkdir -p "$DEST/bin"
        ln -sf "$(command -v redis-server)" "$DEST/bin/redis-server"
        ln -sf "$(command -v redis-cli)" "$DEST/bin/redis-cli"
        echo "install-redis: using $(command -v redis-server) (redis $major) from PATH"
        exit 0
    fi
fi
if ! command -v apt-get >/dev/null 2>&1; then
    echo "install-redis: no redis-server >= 7 on PATH and no apt-get to fetch Debian's; install redis 7 and rerun" >&2
    exit 1
fi
echo "install-redis: downloading Debian's redis-server, redis-tools, liblzf1, libjemalloc2 into $DEST"
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
fetch() { (cd "$work" && apt-get download redis-server redis-tools liblzf1 libjemalloc2 >apt.log 2>&1); }
if ! fetch; then
    # A fresh machine may have no package lists yet.
    if [ "$(id -u)" = 0 ]; then
        echo "install-redis: apt-get update (no package lists yet?)"
        apt-get update -qq >/dev/null 2>&1 || true
    fi
    fetch || { cat "$work/apt.log" >&2; exit 1; }
fi
rm -rf "$DEST.tmp" && mkdir -p "$DEST.tmp/root"
for deb in "$work"/*.deb; do dpkg -x "$deb" "$DEST.tmp/root"; done
mkdir -p "$DEST.tmp/bin"
libdir=$(dirname "$(find "$DEST.tmp/root" -name 'libjemalloc.so.2' | head -1)")
for tool in redis-server redis-cli; do
    # A wrapper that finds the unpacked libraries; exec keeps the pid the caller started.
    cat > "$DEST.tmp/bin/$tool" <<WRAP
#!/bin/sh
here=\$(cd "\$(dirname "\$0")/.." && pwd)
LD_LIBRARY_PATH="\$here/${libdir#$DEST.tmp/}\${LD_LIBRARY_PATH:+:\$LD_LIBRARY_PATH}" exec "\$here/root/usr/bin/$tool" "\$@"
WRAP
    chmod +x "$DEST.tmp/bin/$tool"
done
rm -rf "$DEST" && mv "$DEST.tmp" "$DEST"
echo "install-redis: $("$DEST/bin/redis-server" --version | cut -d' ' -f1-3) in $DEST"

#!/usr/bin/env bash
# Runs the dashboard's browser test (tests/browser/dashboard.test.mjs) in headless Chromium.
#
# What it needs, and where it takes it from (nothing else is downloaded):
# - Debian's chromium (apt), installed when /usr/bin/chromium is missing; playwright's own
#   browser download is never used.
# - node (18 or newer) and npm, installed from Debian (apt: nodejs, npm) when missing.
# - playwright-core, from the npm registry at the version and hash in package-lock.json
#   (`npm ci`, into tests/browser/node_modules, which git ignores). It is pinned at 1.61.1,
#   the newest release that still runs on Debian 12's Node.js 18 (1.62 and later need 20).
# - the release binary: $DRIFTLAB_BIN when set (CI passes the one it built), otherwise
#   `cargo build --release --bin driftlab`.
# The test starts the server itself on an ephemeral port (--port 0) with a temporary data
# directory and stops it at the end; if the test process dies, the trap below stops it.
# It writes docs/screenshots/{results,live}.png (1280 px) and {results,live}-800.png, and
# tests/browser/out/metrics.json.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$(cd "$here/../.." && pwd)"
started=$SECONDS
# A relative DRIFTLAB_BIN is relative to where this script was called from.
if [ -n "${DRIFTLAB_BIN:-}" ] && [ "${DRIFTLAB_BIN#/}" = "$DRIFTLAB_BIN" ]; then
    export DRIFTLAB_BIN="$PWD/$DRIFTLAB_BIN"
fi

if [ "$(id -u)" -eq 0 ]; then sudo_cmd=(); else sudo_cmd=(sudo); fi
apt_updated=0
apt_install() {
    if [ "$apt_updated" -eq 0 ]; then
        "${sudo_cmd[@]}" apt-get update -qq
        apt_updated=1
    fi
    DEBIAN_FRONTEND=noninteractive "${sudo_cmd[@]}" apt-get install -y -qq --no-install-recommends "$@" >/dev/null
}

export CHROMIUM="${CHROMIUM:-/usr/bin/chromium}"
if [ ! -x "$CHROMIUM" ]; then
    echo "browser test: installing Debian's chromium"
    apt_install chromium
fi
if ! command -v node >/dev/null 2>&1 || ! command -v npm >/dev/null 2>&1; then
    echo "browser test: installing Debian's nodejs and npm"
    apt_install nodejs npm
fi
node_major="$(node -p 'process.versions.node.split(".")[0]')"
if [ "$node_major" -lt 18 ]; then
    echo "browser test: node $(node --version) is too old; Node.js 18 or newer is needed" >&2
    exit 1
fi
echo "browser test: node $(node --version), npm $(npm --version), $("$CHROMIUM" --version 2>/dev/null || echo chromium)"

cd "$here"
npm ci --no-audit --no-fund --loglevel=error

if [ -z "${DRIFTLAB_BIN:-}" ]; then
    target="${CARGO_TARGET_DIR:-$root/target}"
    (cd "$root" && cargo build --release --bin driftlab)
    export DRIFTLAB_BIN="$target/release/driftlab"
fi
if [ ! -x "$DRIFTLAB_BIN" ]; then
    echo "browser test: no executable at DRIFTLAB_BIN=$DRIFTLAB_BIN" >&2
    exit 1
fi
echo "browser test: $DRIFTLAB_BIN"

# The test writes its server's pid here; stop that server if it outlives the test. Its
# temporary directories (data, browser profile, files) go under one directory removed here.
pidfile="$here/out/server.pid"
mkdir -p "$here/out"
rm -f "$pidfile"
scratch="$(mktemp -d "${TMPDIR:-/tmp}/driftlab-browser-test.XXXXXX")"
export TMPDIR="$scratch"
cleanup() {
    if [ -f "$pidfile" ]; then
        pid="$(cat "$pidfile")"
        if [ -n "$pid" ] && [ -r "/proc/$pid/cmdline" ] && tr '\0' ' ' <"/proc/$pid/cmdline" | grep -qF -- "$DRIFTLAB_BIN serve "; then
            kill -KILL "$pid" 2>/dev/null || true
        fi
        rm -f "$pidfile"
    fi
    rm -rf "$scratch"
}
trap cleanup EXIT

# One process (no --test): the test's own exit handlers stop the server on any exit.
node --test-reporter=spec dashboard.test.mjs
echo "browser test: $((SECONDS - started)) s in all"

#!/usr/bin/env bash
# Runs the dashboard's browser test (tests/browser/dashboard.test.mjs) in headless Chromium.
#
# Installs Debian's chromium when it is missing (playwright's own browser download does not
# work offline), installs playwright-core from the lockfile with `npm ci`, builds the release
# binary unless DRIFTLAB_BIN names one, and runs the test with node's test runner. The test
# writes docs/screenshots/{results,live}.png and tests/browser/out/metrics.json.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$(cd "$here/../.." && pwd)"

if ! command -v chromium >/dev/null 2>&1 && [ ! -x /usr/bin/chromium ]; then
    echo "browser test: installing Debian's chromium"
    if [ "$(id -u)" -eq 0 ]; then sudo_cmd=(); else sudo_cmd=(sudo); fi
    "${sudo_cmd[@]}" apt-get update -qq
    DEBIAN_FRONTEND=noninteractive "${sudo_cmd[@]}" apt-get install -y -qq chromium >/dev/null
fi
export CHROMIUM="${CHROMIUM:-/usr/bin/chromium}"

if ! command -v node >/dev/null 2>&1; then
    echo "browser test: node is required (Node.js 20 or newer)" >&2
    exit 1
fi

cd "$here"
npm ci --no-audit --no-fund --loglevel=error

if [ -z "${DRIFTLAB_BIN:-}" ]; then
    target="${CARGO_TARGET_DIR:-$root/target}"
    (cd "$root" && cargo build --release --bin driftlab)
    export DRIFTLAB_BIN="$target/release/driftlab"
fi
echo "browser test: $DRIFTLAB_BIN with $CHROMIUM"

node --test --test-reporter=spec --test-timeout=900000 dashboard.test.mjs

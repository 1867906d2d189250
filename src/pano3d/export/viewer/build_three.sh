#!/usr/bin/env bash
# Rebuild three.bundle.min.js from the npm package `three` (MIT, LICENSE alongside) with esbuild.
# Needs node + npm and registry access; the result is committed, so normal use never runs this.
set -euo pipefail
THREE_VERSION=${THREE_VERSION:-0.187.0}
ESBUILD_VERSION=${ESBUILD_VERSION:-0.25.12}
here="$(cd "$(dirname "$0")" && pwd)"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
cd "$work"
npm pack --silent "three@${THREE_VERSION}" >/dev/null
npm install --silent --no-save --no-audit --no-fund "./three-${THREE_VERSION}.tgz" "esbuild@${ESBUILD_VERSION}"
cp "$here/three_entry.js" entry.js
./node_modules/.bin/esbuild entry.js --bundle --minify --format=iife --global-name=THREE \
  --legal-comments=eof --banner:js="/* three.js ${THREE_VERSION} (MIT, see LICENSE) + OrbitControls, bundled by esbuild ${ESBUILD_VERSION} from three_entry.js */" \
  --outfile="$here/three.bundle.min.js"
cp node_modules/three/LICENSE "$here/LICENSE"

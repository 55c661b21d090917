#!/usr/bin/env bash
# Vendors Leaflet (the operator page's map library) from the npm registry into
# edge-server/web/vendor/leaflet/: npm checks the tarball against the registry's integrity
# hash, then only the built files and the licence are kept. `edge-server` embeds them at build
# time (include_bytes!), so the page needs no CDN at run time. Run again to change versions.
set -euo pipefail
cd "$(dirname "$0")/.."
version=1.9.4
out=edge-server/web/vendor/leaflet
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
(cd "$tmp" && npm pack --silent "leaflet@$version" >/dev/null && tar xzf "leaflet-$version.tgz")
mkdir -p "$out"
cp "$tmp/package/dist/leaflet.js" "$tmp/package/dist/leaflet.css" "$tmp/package/LICENSE" "$out/"
(cd "$out" && sha256sum leaflet.js leaflet.css LICENSE > SHA256SUMS)
echo "leaflet $version" > "$out/VERSION"
echo "vendored leaflet $version into $out"

#!/usr/bin/env bash
# Fill docker/wheels/ with wheels of everything the image installs, using the
# HOST's pip (which reaches the package index through this machine's own
# settings), so that `docker build` installs offline (`pip --no-index`).
#
# Why: inside a container built from the debootstrapped base, pip cannot verify
# the package index's TLS certificate on this machine ("self-signed certificate
# in certificate chain"): the host trusts a certificate authority the fresh root
# does not have.  A wheelhouse avoids copying any host trust store into an image.
# Where pip works inside containers, skip this script: the Dockerfile then
# installs from the index itself.
#
# Usage: docker/build-wheelhouse.sh            (PYTHON=python3.11 to pick the interpreter)
# The interpreter must be the image's Python minor version (3.11 for bookworm)
# on the same architecture; wheels are ABI-tagged, and pip refuses wrong ones.
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${PYTHON:-python3}"
OUT=docker/wheels
log() { printf '[build-wheelhouse] %s\n' "$*" >&2; }

ver="$("$PY" -c 'import sys; print("%d.%d" % sys.version_info[:2])')"
[ "$ver" = "${WANT_PYTHON:-3.11}" ] || { log "$PY is Python $ver; the image has ${WANT_PYTHON:-3.11} (set PYTHON)"; exit 1; }
mkdir -p "$OUT"
t0=$(date +%s)
# the project's dependencies as pyproject.toml lists them, and the build backend it names
# (so `pip install --no-index /src` can build the project); the work tree is not touched
mapfile -t REQS < <("$PY" - <<'PYEOF'
import tomllib
with open("pyproject.toml", "rb") as fh:
    meta = tomllib.load(fh)
for req in meta["project"]["dependencies"] + meta["build-system"]["requires"]:
    print(req)
PYEOF
)
# (local index mirrors configured on the host but absent print one warning per package: hidden)
"$PY" -m pip wheel --quiet --wheel-dir "$OUT" "${REQS[@]}" \
    2> >(grep -v 'is neither a file nor a directory' >&2)
log "$(ls "$OUT"/*.whl | wc -l) wheels, $(du -sh "$OUT" | cut -f1), in $(( $(date +%s) - t0 )) s"

#!/usr/bin/env bash
# Build the base image of the wavehil container (default tag wavehil-base:bookworm)
# without pulling anything from an image registry:
#   debootstrap a Debian bookworm "minbase" root with python3, python3-venv,
#   python3-pip and ca-certificates, then `docker import` it.
#
# Usage: docker/build-base-image.sh [TAG]
# Environment:
#   BASE_IMAGE  tag to produce (default wavehil-base:bookworm; the argument wins)
#   MIRROR      Debian mirror for debootstrap (default: the first URIs: line of
#               this host's /etc/apt/sources.list.d/debian.sources, else the
#               first "deb" line of /etc/apt/sources.list)
#   SUITE       Debian suite (default bookworm: python3 is 3.11, as the project needs)
#   FORCE=1     rebuild even if the tag exists
# Needs root, debootstrap and a running Docker engine.
set -euo pipefail

TAG="${1:-${BASE_IMAGE:-wavehil-base:bookworm}}"
SUITE="${SUITE:-bookworm}"
# gcc, libc6-dev, python3-dev: `wavehil compile` (numba.pycc) builds the flight kernels in the image
PACKAGES="python3,python3-venv,python3-pip,ca-certificates,gcc,libc6-dev,python3-dev"

log() { printf '[build-base-image] %s\n' "$*" >&2; }

if [ "${FORCE:-0}" != 1 ] && docker image inspect "$TAG" >/dev/null 2>&1; then
    log "$TAG exists (FORCE=1 rebuilds)"
    exit 0
fi
command -v debootstrap >/dev/null || { log "debootstrap missing: apt-get install debootstrap"; exit 1; }

if [ -z "${MIRROR:-}" ]; then
    if [ -r /etc/apt/sources.list.d/debian.sources ]; then
        MIRROR="$(awk '/^URIs:/ {print $2; exit}' /etc/apt/sources.list.d/debian.sources)"
    fi
    if [ -z "${MIRROR:-}" ] && [ -r /etc/apt/sources.list ]; then
        MIRROR="$(awk '$1 == "deb" && $0 !~ /security/ {for (i = 2; i <= NF; i++) if ($i ~ /^[a-z]+:\/\//) {print $i; exit}}' /etc/apt/sources.list)"
    fi
fi
[ -n "${MIRROR:-}" ] || { log "no Debian mirror found in this host's apt sources: set MIRROR"; exit 1; }

ROOT="$(mktemp -d /tmp/wavehil-base.XXXXXX)"
cleanup() { rm -rf --one-file-system "$ROOT"; }
trap cleanup EXIT

t0=$(date +%s)
log "debootstrap --variant=minbase $SUITE ($PACKAGES) into $ROOT"
if ! debootstrap --variant=minbase --include="$PACKAGES" "$SUITE" "$ROOT" "$MIRROR" >"$ROOT.log" 2>&1; then
    tail -20 "$ROOT.log" >&2
    log "debootstrap failed (full log: $ROOT.log)"
    exit 1
fi
rm -f "$ROOT.log"
# slim the root: apt lists and caches, docs, man pages (python3 stays whole)
chroot "$ROOT" apt-get clean
rm -rf "$ROOT"/var/lib/apt/lists/* "$ROOT"/usr/share/doc/* "$ROOT"/usr/share/man/* "$ROOT"/usr/share/locale/* \
       "$ROOT"/var/cache/debconf/*-old "$ROOT"/var/log/*.log
# the container's apt should use the same mirror the root was built from
printf 'deb %s %s main\n' "$MIRROR" "$SUITE" >"$ROOT/etc/apt/sources.list"
t1=$(date +%s)
log "debootstrap took $((t1 - t0)) s; root is $(du -sh "$ROOT" | cut -f1)"

tar --numeric-owner -C "$ROOT" -c . \
    | docker import \
        --change 'ENV LANG=C.UTF-8' \
        --change 'ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
        --change 'CMD ["/bin/bash"]' \
        --message "debootstrap --variant=minbase $SUITE + $PACKAGES" \
        - "$TAG" >/dev/null
log "imported $TAG in $(( $(date +%s) - t1 )) s: $(docker image inspect -f '{{.Size}}' "$TAG" | awk '{printf "%.0f MB", $1/1e6}')"

#!/usr/bin/env bash
# Install wavehil and its test tools into .venv, then run the whole test suite.
#   bash scripts/test.sh [pytest args]
set -euo pipefail
cd "$(dirname "$0")/.."
# the Zenoh TLS tests make their certificates with the openssl command
if ! command -v openssl >/dev/null 2>&1; then
    if [ "$(id -u)" = 0 ]; then apt-get update -q && apt-get install -y -q openssl; else
        echo "scripts/test.sh: the Zenoh TLS tests need the openssl command (apt-get install openssl)" >&2; fi
fi
# `wavehil compile` (numba.pycc) needs a C compiler and the Python headers; tests/test_aot.py builds with them
if ! command -v cc >/dev/null 2>&1 || ! python3 -c 'import sysconfig, os, sys; sys.exit(not os.path.exists(os.path.join(sysconfig.get_paths()["include"], "Python.h")))'; then
    if [ "$(id -u)" = 0 ]; then apt-get update -q && apt-get install -y -q gcc libc6-dev python3-dev; else
        echo "scripts/test.sh: wavehil compile needs gcc and the Python headers (apt-get install gcc python3-dev)" >&2; fi
fi
python3 -m venv .venv
.venv/bin/pip install -q -e '.[test]'
# the flight kernels compiled ahead of time, once per install (~20 s; needs gcc: without it the runs JIT as before)
.venv/bin/wavehil compile --optional
# MAVProxy is the real GCS of the interop test.  Headless it needs none of its GUI and
# map dependencies (vtk, opencv, ~1 GB), so it is installed without them.
.venv/bin/pip install -q --no-deps MAVProxy==1.8.75 pyserial pynmeagps defusedxml
exec .venv/bin/python -m pytest -q "$@"

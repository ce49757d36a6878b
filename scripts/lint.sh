#!/usr/bin/env bash
# Static checks: ruff (lint and format) and mypy, on the files held to them so far, and
# import-linter's contracts (.importlinter) on the whole package.
#   bash scripts/lint.sh
# Installs wavehil with its pinned lint tools (the `lint` extra) into .venv first, as
# scripts/test.sh does with the test tools, and those too: mypy reads the checked tests'
# imports (pytest, hypothesis).  Exits non-zero if any check fails.
set -euo pipefail
cd "$(dirname "$0")/.."
repo=$PWD
python3 -m venv .venv
.venv/bin/python -m pip install -q -e '.[test,lint]'

# ruff (lint and format) holds the whole repository (the generated dialect excepted, see
# pyproject.toml); mypy is strict on the loop pieces, vehicle/ and groundstation/.
RUFF_FILES=(.)
# The modules mypy checks; pyproject.toml says which are strict ([[tool.mypy.overrides]]).
MYPY_MODULES=(
    -p wavehil.shared.waves -p wavehil.shared.sampling -p wavehil.shared.receivers -p wavehil.shared.lag
    -p wavehil.shared.baseline -p wavehil.shared.options -p wavehil.shared.samples -p wavehil.shared.config
    -p wavehil.shared.monitors -p wavehil.shared.monitor_kernels -m wavehil.vehicle.monitors
    -m wavehil.vehicle -m wavehil.vehicle.node -m wavehil.vehicle.process -m wavehil.vehicle.failsafe
    -m wavehil.vehicle.params -m wavehil.vehicle.backstepping -m wavehil.vehicle.quadrotor
    -m wavehil.groundstation -m wavehil.groundstation.node -m wavehil.groundstation.process
    -m wavehil.groundstation.setpoint -m wavehil.groundstation.trajectory -m wavehil.groundstation.compensator
    -m tests.test_waves -m tests.test_sampling -m tests.test_receivers -m tests.test_compensator
    -m tests.test_backstepping -m tests.test_setpoint
    -m tests.test_layers
)

status=0
echo "== ruff check"
.venv/bin/ruff check "${RUFF_FILES[@]}" || status=1
echo "== ruff format --check"
.venv/bin/ruff format --check "${RUFF_FILES[@]}" || status=1

# mypy and import-linter (grimp) cannot see through setuptools' editable-install import hook:
# grimp finds wavehil/ and nothing mapped under it, and mypy puts the current directory first
# on its search path, where wavehil/ has no shared/.  So both run in a tree of links laid out as
# installed (wavehil/shared -> shared/, ...), made from [tool.setuptools.package-dir]; mypy's
# report names the files as they are in the checkout.
tree=$(mktemp -d)
trap 'rm -rf "$tree"' EXIT
.venv/bin/python - "$tree" <<'EOF'
import os
import sys
import tomllib

tree = sys.argv[1]
with open("pyproject.toml", "rb") as fh:
    package_dir = tomllib.load(fh)["tool"]["setuptools"]["package-dir"]
top = os.path.join(tree, "wavehil")
os.mkdir(top)
for entry in os.listdir(package_dir["wavehil"]):  # the top package's own files and sub-packages
    os.symlink(os.path.abspath(os.path.join(package_dir["wavehil"], entry)), os.path.join(top, entry))
for name, folder in package_dir.items():  # the folders mapped under it
    if name != "wavehil":
        os.symlink(os.path.abspath(folder), os.path.join(tree, *name.split(".")))
os.symlink(os.path.abspath("tests"), os.path.join(tree, "tests"))
EOF
echo "== mypy"
(cd "$tree" && "$repo/.venv/bin/python" -m mypy --config-file "$repo/pyproject.toml" \
    --cache-dir "$repo/.mypy_cache" "${MYPY_MODULES[@]}") \
    | sed -E 's#^wavehil/(shared|vehicle|groundstation|netem)/#\1/#' || status=1

# The layers, no import cycle, installed names only: every import counts, even one inside a
# function.  This is `lint-imports` (that script calls the same function).  Not
# `python -m importlinter.cli`: the module has no main block, so that runs nothing and exits 0.
echo "== import-linter"
(cd "$tree" && "$repo/.venv/bin/python" -c \
    'import sys; from importlinter.cli import lint_imports_command; sys.argv[0] = "lint-imports"; lint_imports_command()' \
    "$repo/.importlinter" --no-cache) || status=1
exit "$status"

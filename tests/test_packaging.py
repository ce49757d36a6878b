"""The wheel installs one top-level name, ``wavehil``, and works on its own.

PyPI has unrelated distributions called ``shared``, ``vehicle`` and ``groundstation``; a wheel
that installed our folders under those names would break them, or be broken by them.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    # a copy of the sources, so a stale build/ of the checkout (setuptools keeps what it copied there
    # before, moved modules included) cannot leak into the wheel under test
    src = tmp_path_factory.mktemp("src") / "wavehil"
    skip = (".git", ".venv", "build", "*.egg-info", "__pycache__", "runs", ".mypy_cache", ".ruff_cache", ".hypothesis")
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(*skip))
    proc = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--quiet", "-w", str(out), str(src)],
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    wheels = list(out.glob("wavehil-*.whl"))
    assert len(wheels) == 1, wheels
    return wheels[0]


def test_the_wheels_only_top_level_name_is_wavehil(wheel):
    with zipfile.ZipFile(wheel) as zf:
        names = zf.namelist()
    tops = {name.split("/", 1)[0] for name in names}
    dist_info = {t for t in tops if t.endswith(".dist-info")}
    print(f"{wheel.name}: {len(names)} files, top level {sorted(tops)}")
    assert tops - dist_info == {"wavehil"}
    # every mandated folder is inside, under its wavehil name, with its package data
    for path in (
        "wavehil/shared/waves.py",
        "wavehil/vehicle/node.py",
        "wavehil/groundstation/node.py",
        "wavehil/netem/model.py",
        "wavehil/app/cli.py",
        "wavehil/__main__.py",
        "wavehil/shared/mavlink/wavehil.xml",
        "wavehil/shared/mavlink/wavehil_v20.py",
        "wavehil/shared/mavlink/wavelink_v20.py",
    ):
        assert path in names, path
    assert any(n.startswith("wavehil/app/dashboard/") and n.endswith(".tcss") for n in names)
    assert not any(n.startswith("tests/") for n in names)
    # and nothing else: every file of the package is a file of the checkout (no stale module of an
    # earlier build), mapped back through [tool.setuptools.package-dir]
    folders = {
        "wavehil/shared/": "shared/",
        "wavehil/vehicle/": "vehicle/",
        "wavehil/groundstation/": "groundstation/",
        "wavehil/netem/": "netem/",
    }
    for name in names:
        if name.startswith("wavehil/") and not name.endswith("/"):
            source = next(
                (folder + name[len(prefix) :] for prefix, folder in folders.items() if name.startswith(prefix)), name
            )
            assert (ROOT / source).is_file(), f"{name} has no source {source}"


def test_the_installed_wheel_runs_without_the_checkout(wheel, tmp_path):
    """Unpacked away from the repository, ``python -m wavehil`` runs a simulation from the wheel's files."""
    target = tmp_path / "site"
    proc = subprocess.run(
        [sys.executable, "-m", "pip", "install", "--no-deps", "--quiet", "--target", str(target), str(wheel)],
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    env = dict(os.environ, PYTHONPATH=str(target))
    code = "import wavehil, wavehil.app.cli, wavehil.shared.mavcodec; print(wavehil.__file__)"
    where = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120
    )
    assert where.returncode == 0, where.stderr[-2000:]
    assert where.stdout.strip().startswith(str(target)), where.stdout
    run = subprocess.run(
        [sys.executable, "-m", "wavehil", "sim", "--duration", "1", "--quiet", "--json", str(tmp_path / "s.json")],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert run.returncode == 0, run.stderr[-2000:]
    assert '"stable": true' in (tmp_path / "s.json").read_text()

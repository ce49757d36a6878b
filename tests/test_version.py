"""``wavehil --version``: the installed distribution's version, or pyproject.toml's when not installed."""

import importlib.metadata
import tomllib
from pathlib import Path

import pytest

from shared import cli

PYPROJECT_VERSION = tomllib.loads((Path(__file__).resolve().parents[1] / "pyproject.toml").read_text())["project"][
    "version"]


def _version_output(capsys) -> str:
    with pytest.raises(SystemExit) as exc:
        cli.main(["--version"])
    assert exc.value.code == 0  # argparse's version action exits 0 after printing
    captured = capsys.readouterr()
    assert captured.err == ""
    return captured.out


def test_version_prints_the_installed_distribution_version(capsys):
    out = _version_output(capsys)
    assert out == f"wavehil {importlib.metadata.version('wavehil')}\n"
    assert out == "wavehil 0.1.0\n"


def test_version_falls_back_to_pyproject_when_not_installed(capsys, monkeypatch):
    def not_installed(name):
        raise importlib.metadata.PackageNotFoundError(name)

    monkeypatch.setattr(importlib.metadata, "version", not_installed)
    # the fallback constant in shared/cli.py must track pyproject.toml's version
    assert _version_output(capsys) == f"wavehil {PYPROJECT_VERSION}\n"

"""``wavehil --version``: one version, ``wavehil.__version__``, which the wheel's metadata is built from."""

import importlib.metadata

import pytest

import wavehil
from wavehil.app import cli


def _version_output(capsys) -> str:
    with pytest.raises(SystemExit) as exc:
        cli.main(["--version"])
    assert exc.value.code == 0  # argparse's version action exits 0 after printing
    captured = capsys.readouterr()
    assert captured.err == ""
    return captured.out


def test_version_prints_the_package_version(capsys):
    assert _version_output(capsys) == f"wavehil {wavehil.__version__}\n"


def test_installed_metadata_carries_the_same_version():
    # pyproject.toml reads the version from wavehil.__version__ (dynamic), so the two cannot drift
    assert importlib.metadata.version("wavehil") == wavehil.__version__

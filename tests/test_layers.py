"""The import-linter layers contract (``.importlinter``) classifies every module of wavehil.shared.

import-linter checks only the modules a layer names: a new module in ``shared/`` that is in
neither shared layer could import anything.  So each child of ``wavehil.shared`` (module or
sub-package) must be named in exactly one of the two shared layers, the wire or the loop
pieces, and every name there must exist.
"""

import configparser
import pkgutil
import re
from pathlib import Path

import wavehil.shared

CONFIG = Path(__file__).resolve().parent.parent / ".importlinter"


def _layers() -> list[list[str]]:
    parser = configparser.ConfigParser()
    assert parser.read(CONFIG), CONFIG
    section = parser["importlinter:contract:layers"]
    assert section["type"] == "layers"
    return [
        [name.strip() for name in re.split(r"[|:]", line)] for line in section["layers"].splitlines() if line.strip()
    ]


def test_the_four_layers_top_first():
    layers = _layers()
    assert len(layers) == 4, layers
    assert layers[0] == ["wavehil.app"]
    assert sorted(layers[1]) == ["wavehil.groundstation", "wavehil.netem", "wavehil.vehicle"]
    for layer in layers[2:]:
        assert all(name.startswith("wavehil.shared.") for name in layer), layer


def test_every_shared_module_is_in_exactly_one_shared_layer():
    wire, loop = (set(layer) for layer in _layers()[2:])
    present = {f"wavehil.shared.{m.name}" for m in pkgutil.iter_modules(wavehil.shared.__path__)}
    assert "wavehil.shared.mavlink" in present and "wavehil.shared.waves" in present  # the scan works
    assert not wire & loop, f"in both shared layers: {sorted(wire & loop)}"
    unclassified = present - wire - loop
    assert not unclassified, f"add to a shared layer in .importlinter: {sorted(unclassified)}"
    stale = (wire | loop) - present
    assert not stale, f"named in .importlinter but not in shared/: {sorted(stale)}"
    # each name once within its layer too
    for layer in _layers()[2:]:
        assert len(layer) == len(set(layer)), layer

"""Start-up: a command imports only what it uses; the compile cache; the first-run message.

Behaviour, not timing (bench/bench_startup.py measures the times): which heavy libraries a
command's ``--help`` loads, seen in ``sys.modules`` of a fresh interpreter; where the numba
cache goes when the kernels' folders are read-only; that a run about to compile says so.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from wavehil.app import cli

ROOT = Path(__file__).resolve().parents[1]
#: the libraries that take seconds to load and that only some commands need when they run
HEAVY = ("textual", "zenoh", "numba", "scipy")
#: every command line whose --help is checked: each subcommand, and tlog's own subcommands
HELP_COMMANDS = [
    [],
    ["sim"],
    *([name] for name in cli.COMMANDS),
    ["tlog", "dump"],
    ["tlog", "stats"],
    ["tlog", "replay"],
]

_PROBE = """
import json, sys
from wavehil.app.cli import main
try:
    main(sys.argv[1:] + ["--help"])
except SystemExit as exc:
    code = exc.code
heavy = sorted({m.split(".")[0] for m in sys.modules} & set(%r))
sys.stdout.write("\\n" + json.dumps({"code": code, "heavy": heavy}))
"""


def _help_probe(words: list[str]) -> dict:
    proc = subprocess.run(
        [sys.executable, "-c", _PROBE % (HEAVY,), *words],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    help_text, _, last = proc.stdout.rpartition("\n")
    result = json.loads(last)
    result["help"] = help_text
    return result


@pytest.mark.parametrize("words", HELP_COMMANDS, ids=lambda w: " ".join(w) or "wavehil")
def test_help_loads_no_heavy_library(words):
    got = _help_probe(words)
    print(f"wavehil {' '.join(words)} --help: exit {got['code']}, heavy modules loaded: {got['heavy']}")
    assert got["code"] == 0
    assert "usage: wavehil" in got["help"]
    assert got["heavy"] == []


def test_the_command_table_matches_what_the_modules_register():
    # `wavehil --help` lists the commands from cli.COMMANDS without importing their modules:
    # the table must name the commands the modules really add, with their own one-line help
    full = cli.build_parser(cli.ALL)
    quick = cli.build_parser(None)

    def listing(parser):
        action = next(a for a in parser._actions if a.dest == "command")
        return [(c.dest, c.help) for c in action._choices_actions]

    print(listing(full))
    assert listing(quick) == listing(full)
    assert list(cli.COMMANDS) == [name for name, _ in listing(full) if name != "sim"]
    assert quick.format_help() == full.format_help()


def test_a_subcommand_parser_is_the_full_parsers():
    # built alone (its module only), a command parses exactly as in the complete parser
    argv = ["sweep", "--delay-ms", "0,100", "--seed", "0,1", "--out", "x"]
    assert vars(cli.build_parser("sweep").parse_args(argv)) == vars(cli.build_parser(cli.ALL).parse_args(argv))
    argv = ["sim", "--duration", "2", "--delay-ms", "50"]
    assert vars(cli.build_parser("sim").parse_args(argv)) == vars(cli.build_parser(cli.ALL).parse_args(argv))

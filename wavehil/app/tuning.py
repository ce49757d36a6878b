"""Tuning files: the ε and lag gains ``wavehil tune`` recommends, as TOML that ``sim``, ``up`` and scenarios read.

::

    # wavehil tuning file …
    [gains]
    kp = 2.0
    ki = 4.0
    omega_i = 1.06

    [run]
    epsilon = 6.0

    [tuned_for]
    profile = "scenario delay_500ms (scenarios/delay_500ms.toml)"
    cost = 5.46
    …

``[gains]`` ``kp``, ``ki``, ``omega_i``, ``epsilon_b`` (the lag's K_P, K_I, ω_I, ε_b) and ``[run]``
``epsilon`` (the scattering gain ε) carry the key names of scenario files, every key optional;
``[tuned_for]`` says what the tuning was found for and is not applied.  Validation is strict:
unknown keys and bad values raise :class:`TuningError` naming the file and the key.

Who reads it: ``wavehil sim --tuning FILE`` and ``wavehil up --tuning FILE`` (over the defaults or
``--loop-config``, under explicit flags; :func:`wavehil.app.flags.resolve_loop`), the same flag
on a scenario run (over the scenario, :func:`wavehil.app.scenario_cli.apply_cli_overrides`) and a
scenario's top-level ``tuning = "file.toml"`` key (under the scenario's own keys).  This module
imports nothing of the application, so all of them can.
"""

from __future__ import annotations

import json
import math
import os
import tomllib
from typing import Any

from wavehil.shared.config import ConfigError, LoopConfig

__all__ = ["TuningError", "apply_tuning", "read_tuning", "write_tuning"]


class TuningError(ConfigError):
    """A tuning file is unreadable or invalid; the message names the file and the key."""

    def __init__(self, file: str, key: str, message: str):
        self.file = file
        self.key = key
        super().__init__(f"{file}: {key}: {message}" if key else f"{file}: {message}")


#: ``[section] key`` → LoopConfig field, and the least value (exclusive unless 0 is allowed).
_TUNING_KEYS: dict[tuple[str, str], str] = {
    ("gains", "kp"): "kp",
    ("gains", "ki"): "ki",
    ("gains", "omega_i"): "omega_i",
    ("gains", "epsilon_b"): "epsilon_b",
    ("run", "epsilon"): "epsilon",
}
_TUNED_FOR_KEYS: dict[str, type] = {
    "profile": str,
    "steps": str,
    "command": str,
    "seeds": list,
    "search_seed": int,
    "budget": int,
    "evaluations": int,
    "cost": float,
    "default_cost": float,
    "overshoot_weight": float,
    "interrupted": bool,
}


def _check_tuned_for(path: str, table: Any) -> None:
    if not isinstance(table, dict):
        raise TuningError(path, "tuned_for", f"must be a table, got {table!r}")
    for key, value in table.items():
        where = f"tuned_for.{key}"
        if key not in _TUNED_FOR_KEYS:
            raise TuningError(path, where, f"unknown key (allowed: {', '.join(sorted(_TUNED_FOR_KEYS))})")
        want = _TUNED_FOR_KEYS[key]
        ok = (
            isinstance(value, (int, float)) and not isinstance(value, bool)
            if want is float
            else isinstance(value, int) and not isinstance(value, bool)
            if want is int
            else isinstance(value, list) and all(isinstance(x, int) and not isinstance(x, bool) for x in value)
            if want is list
            else isinstance(value, want)
        )
        if not ok:
            kind = {float: "a number", int: "an integer", list: "an array of integers", str: "a string"}
            raise TuningError(path, where, f"must be {kind.get(want, 'true or false')}, got {value!r}")


def read_tuning(path) -> dict[str, float]:
    """The loop settings of a tuning file: ``{LoopConfig field: value}`` (TuningError if bad).

    Strict: only ``[gains]`` (kp, ki, omega_i, epsilon_b), ``[run]`` (epsilon) and ``[tuned_for]``
    are allowed; values must be finite numbers in the loop's ranges (K_P >= 0, the others > 0).
    """
    file = os.fspath(path)
    try:
        with open(file, "rb") as fh:
            doc = tomllib.load(fh)
    except FileNotFoundError:
        raise TuningError(file, "", "no such tuning file") from None
    except IsADirectoryError:
        raise TuningError(file, "", "is a directory, not a tuning file") from None
    except OSError as exc:
        raise TuningError(file, "", f"cannot read: {exc.strerror or exc}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise TuningError(file, "", f"not valid TOML: {exc}") from None
    sections = {s for s, _ in _TUNING_KEYS} | {"tuned_for"}
    values: dict[str, float] = {}
    for section, table in doc.items():
        if section not in sections:
            raise TuningError(file, section, f"unknown key (allowed: {', '.join(sorted(sections))})")
        if section == "tuned_for":
            _check_tuned_for(file, table)
            continue
        if not isinstance(table, dict):
            raise TuningError(file, section, f"must be a table, got {table!r}")
        allowed = sorted(k for s, k in _TUNING_KEYS if s == section)
        for key, value in table.items():
            where = f"{section}.{key}"
            if key not in allowed:
                raise TuningError(file, where, f"unknown key (allowed: {', '.join(allowed)})")
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise TuningError(file, where, f"must be a finite number, got {value!r}")
            if value < 0 or (value == 0 and key != "kp"):
                raise TuningError(file, where, f"must be {'>= 0' if key == 'kp' else '> 0'}, got {value!r}")
            values[_TUNING_KEYS[(section, key)]] = float(value)
    if not values:
        raise TuningError(file, "", "sets nothing (expected [gains] and/or [run] epsilon)")
    try:
        LoopConfig().replace(**values)
    except ConfigError as exc:
        raise TuningError(file, "", str(exc)) from None
    return values


def apply_tuning(loop: LoopConfig, path) -> LoopConfig:
    """``loop`` with the settings of the tuning file at ``path`` (TuningError if bad)."""
    values = read_tuning(path)
    try:
        return loop.replace(**values)
    except ConfigError as exc:
        raise TuningError(os.fspath(path), "", str(exc)) from None


def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else ("inf" if value > 0 else "-inf" if value < 0 else "nan")
    if isinstance(value, int):
        return str(value)
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)  # a TOML basic string
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"no TOML form for {value!r}")


def write_tuning(path, values: dict[str, float], tuned_for: dict[str, Any]) -> None:
    """Write a tuning file: ``values`` (LoopConfig fields of :data:`_TUNING_KEYS`) and ``[tuned_for]``."""
    by_section: dict[str, list[str]] = {}
    for (section, key), fld in _TUNING_KEYS.items():
        if fld in values:
            by_section.setdefault(section, []).append(f"{key} = {_toml_value(float(values[fld]))}")
    lines = [
        "# wavehil tuning file, written by `wavehil tune`: ε and the lag gains for the profile in [tuned_for].",
        '# Use it with `wavehil sim --tuning FILE`, `wavehil up --tuning FILE` or `tuning = "FILE"` in a',
        "# scenario; flags given explicitly (and a scenario's own [gains] / [run] keys) still win.",
    ]
    for section in ("gains", "run"):
        if section in by_section:
            lines += ["", f"[{section}]", *by_section[section]]
    lines += ["", "[tuned_for]"]
    for key, value in tuned_for.items():
        if key not in _TUNED_FOR_KEYS:
            raise ValueError(f"tuned_for.{key} is not a tuning-file key")
        lines.append(f"{key} = {_toml_value(value)}")
    with open(os.fspath(path), "w") as fh:
        fh.write("\n".join(lines) + "\n")

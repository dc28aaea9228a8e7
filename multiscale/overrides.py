"""Scenario overrides and TOML dumping: the one sweep mechanism.

A scenario is nested dicts and lists (what ``tomllib`` reads). An *override* sets one value in it by a
dotted path, ``"dem.cell.n_particles"`` or ``"traction.1.follow.b"`` (an integer component indexes a
list: arrays of tables). :func:`apply` returns a modified deep copy; :func:`sweep` gives the scenarios of
one key taking several values (``[sweep]`` of the ``fem`` kind); :func:`dump_toml` writes a scenario back
as TOML text (what a benchmark writes beside each variant it runs).
"""
from __future__ import annotations

import copy
import json

from .errors import ScenarioError


def _step(node, part: str, dotted: str, create: bool):
    if isinstance(node, list):
        try:
            return node[int(part)]
        except (ValueError, IndexError):
            raise ScenarioError(f"override {dotted!r}: {part!r} is not an index of a list of "
                                f"{len(node)} tables") from None
    if not isinstance(node, dict):
        raise ScenarioError(f"override {dotted!r}: {part!r} is below a value, not a table")
    if part not in node:
        if not create:
            raise ScenarioError(f"override {dotted!r}: no table {part!r}")
        node[part] = {}
    return node[part]


def set_value(data: dict, dotted: str, value, *, create: bool = True) -> None:
    """Set ``value`` at ``dotted`` in ``data`` (in place); missing tables are made when ``create``."""
    *path, key = dotted.split(".")
    node = data
    for part in path:
        node = _step(node, part, dotted, create)
    if isinstance(node, list):
        try:
            node[int(key)] = value
        except (ValueError, IndexError):
            raise ScenarioError(f"override {dotted!r}: {key!r} is not an index of a list of {len(node)}") from None
    elif isinstance(node, dict):
        node[key] = value
    else:
        raise ScenarioError(f"override {dotted!r}: {path[-1]!r} is a value, not a table")


def apply(data: dict, overrides: dict, *, drop=(), create: bool = True) -> dict:
    """A deep copy of ``data`` without the top-level keys ``drop``, with ``overrides`` ({dotted: value})
    set in order (:func:`set_value`)."""
    out = copy.deepcopy(data)
    for k in drop:
        out.pop(k, None)
    for dotted, v in overrides.items():
        set_value(out, dotted, v, create=create)
    return out


def sweep(data: dict, dotted: str, values, name, *, drop=()):
    """``[(name(v), scenario)]``: one copy of ``data`` per value ``v`` of ``dotted`` (:func:`apply`, the
    path must exist), named by ``name(v)``."""
    return [(name(v), apply(data, {dotted: v}, drop=drop, create=False)) for v in values]


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {v!r} to TOML")


def dump_toml(d: dict, prefix: str = "") -> str:
    """TOML text of nested dicts of scalars and lists (what a scenario holds; arrays of tables are not
    written: TypeError)."""
    lines = [f"{k} = {_toml_value(v)}" for k, v in d.items() if not isinstance(v, dict)]
    for k, v in d.items():
        if isinstance(v, dict):
            name = f"{prefix}{k}"
            lines += ["", f"[{name}]", dump_toml(v, name + ".")]
    return "\n".join(lines)

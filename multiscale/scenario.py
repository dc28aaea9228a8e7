"""Scenario files (TOML): loading and key-by-key validation.

A scenario is a TOML file with a top-level ``kind`` naming what to run (see
:data:`multiscale.runners.KINDS`). Every reader goes through :class:`Table`, so a malformed or
incomplete file fails before any work with a message that names the bad key, e.g.
``scenario.toml: [material] E: must be > 0, got -1``.
"""
from __future__ import annotations

import difflib
import math
import tomllib
from pathlib import Path
from typing import Any, Callable


from .errors import ScenarioError


#: Upper bound of every ``steps`` key (load steps, history rows). The cheapest step there is, one
#: material point, costs 0.7 ms (Drucker-Prager) to 6 ms (Matsuoka-Nakai) here and adds a 240-300 byte
#: row to history.csv; a million steps is already 10 min to 2 h and a 300 MB history, and an FE or DEM
#: step costs far more. Larger counts are typos (or need a smaller path).
MAX_STEPS = 1_000_000

_TYPE_NAMES = {float: "a number", int: "an integer", str: "a string", bool: "true or false",
               list: "a list", dict: "a table"}


class Table:
    """A view on one TOML table that hands out validated values and rejects unknown keys.

    >>> t = Table({"E": 1e6}, "material", "s.toml")
    >>> t.number("E", positive=True)
    1000000.0
    >>> t.finish()   # raises if a key was never read (a typo in the file)
    """

    def __init__(self, data: dict, path: str = "", source: str = "scenario"):
        if not isinstance(data, dict):
            raise ScenarioError(f"{source}: [{path}] must be a table")
        self.data, self.path, self.source = data, path, source
        self._seen: set[str] = set()

    # -- errors --------------------------------------------------------------------------------
    def where(self, key: str) -> str:
        return f"{self.source}: [{self.path}] {key}" if self.path else f"{self.source}: {key}"

    def error(self, key: str, msg: str) -> ScenarioError:
        return ScenarioError(f"{self.where(key)}: {msg}")

    @staticmethod
    def _close(key: str, candidates) -> str | None:
        """The candidate nearest to ``key`` (case-insensitive, difflib ratio >= 0.75), or None."""
        cands = {str(c).lower(): c for c in candidates if c != key}
        hit = difflib.get_close_matches(str(key).lower(), list(cands), n=1, cutoff=0.75)
        return cands[hit[0]] if hit else None

    # -- access --------------------------------------------------------------------------------
    def has(self, key: str) -> bool:
        return key in self.data

    def raw(self, key: str, default: Any = ..., kind=None):
        self._seen.add(key)
        if key not in self.data:
            if default is ...:
                near = self._close(key, set(self.data) - self._seen)
                hint = f"; the file has {near!r}: a misspelling of {key!r}?" if near is not None else ""
                raise self.error(key, "missing (required)" + hint)
            return default
        v = self.data[key]
        if kind is not None:
            ok = isinstance(v, kind) and not (kind in (int, float) and isinstance(v, bool))
            if kind is float and isinstance(v, int) and not isinstance(v, bool):
                v, ok = float(v), True
            if not ok:
                raise self.error(key, f"must be {_TYPE_NAMES.get(kind, kind)}, got {v!r}")
        return v

    def number(self, key: str, default: Any = ..., *, positive=False, nonnegative=False,
               lo=None, hi=None, check: Callable[[float], str | None] | None = None) -> float:
        v = self.raw(key, default, float)
        if v is None:
            return v
        v = float(v)
        if not math.isfinite(v):
            raise self.error(key, f"must be finite, got {v!r}")
        if positive and v <= 0:
            raise self.error(key, f"must be > 0, got {v!r}")
        if nonnegative and v < 0:
            raise self.error(key, f"must be >= 0, got {v!r}")
        if lo is not None and v < lo:
            raise self.error(key, f"must be >= {lo}, got {v!r}")
        if hi is not None and v > hi:
            raise self.error(key, f"must be <= {hi}, got {v!r}")
        if check is not None and (msg := check(v)):
            raise self.error(key, msg)
        return v

    def integer(self, key: str, default: Any = ..., *, lo=None, hi=None) -> int:
        v = self.raw(key, default, int)
        if v is None:
            return v
        if lo is not None and v < lo:
            raise self.error(key, f"must be >= {lo}, got {v!r}")
        if hi is not None and v > hi:
            raise self.error(key, f"must be <= {hi}, got {v!r}")
        return int(v)

    def steps(self, key: str = "steps", default: Any = ...) -> int:
        """A step count in 1..:data:`MAX_STEPS` (load steps or history rows)."""
        v = self.integer(key, default, lo=1)
        if v is not None and v > MAX_STEPS:
            raise self.error(key, f"must be <= {MAX_STEPS} (a million steps already takes 10 min to 2 h "
                                  f"and writes a 300 MB history for one material point), got {v}")
        return v

    def string(self, key: str, default: Any = ..., *, choices=None) -> str:
        v = self.raw(key, default, str)
        if choices is not None and v is not None and v not in choices:
            raise self.error(key, f"must be one of {', '.join(map(repr, choices))}, got {v!r}")
        return v

    def boolean(self, key: str, default: Any = ...) -> bool:
        return self.raw(key, default, bool)

    def numbers(self, key: str, default: Any = ..., *, length=None) -> list[float]:
        v = self.raw(key, default, list)
        if v is None:
            return v
        try:
            out = [float(x) for x in v if not isinstance(x, bool)]
        except (TypeError, ValueError):
            out = []
        if len(out) != len(v):
            raise self.error(key, f"must be a list of numbers, got {v!r}")
        if length is not None and len(out) != length:
            raise self.error(key, f"must have {length} entries, got {len(out)}")
        return out

    def table(self, key: str, default: Any = ...) -> "Table | None":
        v = self.raw(key, default, dict)
        if v is None:
            return None
        return Table(v, f"{self.path}.{key}" if self.path else key, self.source)

    def path_value(self, key: str, base: Path, default: Any = ..., must_exist=True) -> Path | None:
        v = self.string(key, default)
        if v is None:
            return None
        p = Path(v)
        if not p.is_absolute():
            p = (base / p).resolve()
        if must_exist and not p.exists():
            raise self.error(key, f"file not found: {p}")
        return p

    def finish(self):
        """Raise for keys that no reader asked for (typos)."""
        extra = sorted(set(self.data) - self._seen)
        if extra:
            def named(k):
                near = self._close(k, self._seen)
                return f"{k!r} (did you mean {near!r}?)" if near is not None else repr(k)
            also = f" (also: {', '.join(named(k) for k in extra[1:])})" if extra[1:] else ""
            near = self._close(extra[0], self._seen)
            hint = f"; did you mean {near!r}?" if near is not None else ""
            raise self.error(extra[0], "unknown key" + hint + also)


def load(path: str | Path) -> Table:
    """Read a scenario file; returns the root :class:`Table` (with ``kind`` already checked)."""
    path = Path(path)
    if not path.is_file():
        raise ScenarioError(f"{path}: scenario file not found")
    try:
        with open(path, "rb") as f:
            data = tomllib.load(f)
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(f"{path}: not valid TOML: {e}") from None
    except UnicodeDecodeError as e:
        raise ScenarioError(f"{path}: not a text file (byte {e.start} is not UTF-8); a scenario is a TOML "
                            "text file, see demos/") from None
    except OSError as e:
        raise ScenarioError(f"{path}: cannot read the scenario file: {e.strerror or e}") from None
    root = Table(data, "", str(path))
    from .runners import KINDS
    root.string("kind", choices=sorted(KINDS))
    return root

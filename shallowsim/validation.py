"""The input layer's tools: YAML reading, `--set` overrides and the checks every key goes through.

case.py, sweep.py and the methods' parameter declarations all validate with these, so a
problem is always reported the same way: one line naming the dotted key and what is wrong,
with the closest valid word suggested (``sph.kernel: must be one of ..., got the text
'wendland'; did you mean 'wendland_c2'?``).

Method parameters are declared once, next to their dataclass field, with `choice`, `number`,
`flag` and `internal`; `parse_options` validates a case section against those declarations.
"""
from __future__ import annotations

import dataclasses
import difflib
import math
import re
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from .errors import CaseError
from .geometry import self_intersection, signed_area


# --------------------------------------------------------------------------- messages
def one_line(text: str) -> str:
    return " ".join(str(text).split())


def fail(path: str, message: str):
    raise CaseError(one_line(f"{path}: {message}"))


def kind_of(value) -> str:
    """How a value is named in a message: 'a number (7)', "the text 'abc'", 'a list'..."""
    if value is None:
        return "nothing"
    if isinstance(value, bool):
        return f"a boolean ({value})"
    if isinstance(value, (int, float)):
        return f"a number ({value})"
    if isinstance(value, str):
        text = one_line(value)
        return f"the text '{text if len(text) <= 40 else text[:37] + '...'}'"
    if isinstance(value, list):
        return "a list"
    if isinstance(value, dict):
        return "a mapping"
    return type(value).__name__


def suggestion(word, allowed) -> str | None:
    close = difflib.get_close_matches(str(word), [str(a) for a in allowed], n=1)
    return close[0] if close else None


def check_keys(d: dict, path: str, allowed, what: str = "key") -> None:
    """Every key of `d` must be one of `allowed`; an unknown one is named with the closest valid key."""
    allowed = list(allowed)
    for key in d:
        if not isinstance(key, str) or key not in allowed:
            close = suggestion(key, allowed)
            if close:
                hint = f" (did you mean '{close}'?)"
            elif allowed:
                hint = f" (valid keys: {', '.join(allowed)})"
            else:
                hint = f" ({path} takes no keys in this version)"
            fail(f"{path}.{key}" if path else str(key), f"unknown {what}{hint}")


# --------------------------------------------------------------------------- values
def mapping(value, path: str) -> dict:
    if not isinstance(value, dict):
        fail(path, f"must be a mapping, got {kind_of(value)}")
    return value


def number(d: dict, key: str, path: str, default=None, *, required=False, minimum=None,
           exclusive_minimum=None, maximum=None, integer=False):
    """d[key] as a finite float (or int with `integer`) within the bounds; `default` when absent."""
    full = f"{path}.{key}" if path else key
    if key not in d or d[key] is None:
        if required and default is None:
            fail(full, "is required")
        return default
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        fail(full, f"must be a number, got {kind_of(v)}")
    if integer and not float(v).is_integer():
        fail(full, f"must be a whole number, got {v}")
    if not math.isfinite(v):
        fail(full, f"must be finite, got {v}")
    if minimum is not None and v < minimum:
        fail(full, f"must be >= {minimum:g}, got {v:g}")
    if exclusive_minimum is not None and v <= exclusive_minimum:
        fail(full, f"must be > {exclusive_minimum:g}, got {v:g}")
    if maximum is not None and v > maximum:
        fail(full, f"must be <= {maximum:g}, got {v:g}")
    return int(v) if integer else float(v)


def choice(d: dict, key: str, path: str, choices, default=None, *, required=False) -> str:
    full = f"{path}.{key}" if path else key
    if key not in d or d[key] is None:
        if required:
            fail(full, f"is required (one of {', '.join(choices)})")
        return default
    v = d[key]
    if not isinstance(v, str) or v not in choices:
        close = suggestion(v, choices)
        hint = f"; did you mean '{close}'?" if close else ""
        fail(full, f"must be one of {', '.join(choices)}, got {kind_of(v)}{hint}")
    return v


def boolean(d: dict, key: str, path: str, default: bool) -> bool:
    if key not in d or d[key] is None:
        return default
    if not isinstance(d[key], bool):
        fail(f"{path}.{key}", f"must be true or false, got {kind_of(d[key])}")
    return d[key]


def vector(value, path: str, length: int | None = None) -> np.ndarray:
    if isinstance(value, bool) or not isinstance(value, (list, tuple)):
        fail(path, f"must be a list of numbers, got {kind_of(value)}")
    for k, x in enumerate(value):
        if isinstance(x, bool) or not isinstance(x, (int, float)):
            fail(path, f"must be a list of numbers, got {kind_of(x)} at position {k}")
    if length is not None and len(value) != length:
        fail(path, f"must have {length} numbers, got {len(value)}")
    arr = np.asarray(value, dtype=float)
    if not np.all(np.isfinite(arr)):
        fail(path, "must contain finite numbers")
    return arr


def points(value, path: str, min_points: int) -> np.ndarray:
    if not isinstance(value, list) or not value:
        fail(path, f"must be a list of [x, y] pairs, got {kind_of(value)}")
    rows = [vector(p, f"{path}[{k}]", 2) for k, p in enumerate(value)]
    if len(rows) < min_points:
        fail(path, f"needs at least {min_points} points, got {len(rows)}")
    return np.array(rows)


def polygon(value, path: str) -> np.ndarray:
    """A simple polygon of >= 3 distinct vertices (a repeated closing vertex is dropped)."""
    v = points(value, path, 3)
    if len(v) > 3 and np.allclose(v[0], v[-1]):
        v = v[:-1]
    elif np.allclose(v[0], v[-1]):
        fail(path, "needs at least 3 distinct vertices")
    dup = np.nonzero(np.all(np.isclose(v, np.roll(v, -1, axis=0)), axis=1))[0]
    if len(dup):
        fail(f"{path}[{dup[0]}]", "repeats the next vertex (zero-length edge)")
    # before the area test: a symmetric bow-tie has zero signed area but is a crossing, not a line
    crossing = self_intersection(v)
    if crossing is not None:
        fail(path, f"is self-intersecting: edge {crossing[0]} crosses edge {crossing[1]}")
    extent = float(np.max(np.ptp(v, axis=0)))
    if abs(signed_area(v)) <= 1e-12 * extent * extent:
        fail(path, "has zero area (collinear vertices)")
    return v


# --------------------------------------------------------------------------- declared options
@dataclasses.dataclass(frozen=True)
class Option:
    """How one parameter is validated: its allowed words, or its numeric bounds, or true/false."""
    kind: str                                  # choice | number | flag | internal
    choices: tuple = ()
    minimum: float | None = None
    exclusive_minimum: float | None = None
    maximum: float | None = None
    integer: bool = False
    help: str = ""


def option_choice(default: str, allowed: tuple, help: str = ""):
    """A word option: one of `allowed` (in the order messages list them), `default` when absent."""
    if default not in allowed:
        raise ValueError(f"default {default!r} is not among {allowed}")
    return dataclasses.field(default=default, metadata={"option": Option("choice", choices=tuple(allowed),
                                                                         help=help)})


def option_number(default: float, *, minimum=None, exclusive_minimum=None, maximum=None, integer=False,
                  help: str = ""):
    return dataclasses.field(default=default, metadata={"option": Option(
        "number", minimum=minimum, exclusive_minimum=exclusive_minimum, maximum=maximum, integer=integer,
        help=help)})


def option_flag(default: bool, help: str = ""):
    return dataclasses.field(default=default, metadata={"option": Option("flag", help=help)})


def option_internal(default, help: str = ""):
    """Set by the method's own case adjustments, never read from a case file."""
    return dataclasses.field(default=default, metadata={"option": Option("internal", help=help)})


def options_of(cls) -> dict[str, Option]:
    """The declared options of a parameters dataclass, by field name (internal ones included)."""
    return {f.name: f.metadata["option"] for f in dataclasses.fields(cls) if "option" in f.metadata}


def user_keys(cls) -> list[str]:
    return [name for name, opt in options_of(cls).items() if opt.kind != "internal"]


def parse_options(cls, section, path: str, presets: dict | None = None):
    """A parameters dataclass from a case section, each key checked against its declaration.

    `presets` maps a preset name to field values; `preset: NAME` starts from them (the keys
    given beside it still win), `preset: default` from the dataclass defaults.
    """
    section = mapping(section if section is not None else {}, path)
    presets = presets or {}
    check_keys(section, path, user_keys(cls) + (["preset"] if presets else []))
    params = cls()
    if "preset" in section:
        name = choice(section, "preset", path, ("default", *presets))
        if name != "default":
            params = cls(**presets[name])
    for name, opt in options_of(cls).items():
        if opt.kind == "internal" or name not in section:
            continue
        current = getattr(params, name)
        if opt.kind == "choice":
            value = choice(section, name, path, opt.choices, current)
        elif opt.kind == "flag":
            value = boolean(section, name, path, current)
        else:
            value = number(section, name, path, current, minimum=opt.minimum,
                           exclusive_minimum=opt.exclusive_minimum, maximum=opt.maximum, integer=opt.integer)
        setattr(params, name, value)
    return params


# --------------------------------------------------------------------------- YAML
class _Loader(yaml.SafeLoader):
    """PyYAML's safe loader, also reading 1e-3 / 2E5 / 1.0e3 as numbers (YAML 1.2), not as text."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^(?:[-+]?[0-9][0-9_]*(?:\.[0-9_]*)?[eE][-+]?[0-9]+|[-+]?\.[0-9][0-9_]*[eE][-+]?[0-9]+)$"),
    list("-+.0123456789"))


def parse_yaml(text: str):
    """YAML text to plain data with the safe loader (no tags that build objects)."""
    return yaml.load(text, Loader=_Loader)


def load_yaml(path: Path) -> dict:
    """Read a case or sweep file into a mapping; unreadable or non-YAML files are CaseErrors."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise CaseError(f"{path}: no such case file") from None
    except OSError as err:
        raise CaseError(f"{path}: cannot read ({err.strerror})") from None
    except UnicodeDecodeError as err:
        raise CaseError(f"{path}: not a text file (byte {err.start} is not UTF-8)") from None
    try:
        data = parse_yaml(text)
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(err, "problem", None) or "invalid YAML"
        context, cmark = getattr(err, "context", None), getattr(err, "context_mark", None)
        if context and cmark is not None and mark is not None and cmark.line != mark.line:
            problem += f" ({context} opened at line {cmark.line + 1}, column {cmark.column + 1})"
        raise CaseError(one_line(f"{path.name}: not valid YAML{where}: {problem}")) from None
    if not isinstance(data, dict):
        raise CaseError(f"{path.name}: a case file must be a YAML mapping, got {kind_of(data)}")
    return data


DOTTED_KEY = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*")

# a key that selects one of exclusive alternatives replaces its siblings when set
ALTERNATIVES = (("spacing", "count"), ("cfl", "dt"), ("depth", "free_surface"),
                ("interval", "polygon", "rectangle"), ("output_interval", "output_times"))


def apply_overrides(data: dict, overrides) -> dict:
    """Apply `--set key.sub=value` overrides (a list of KEY=VALUE, values read as YAML, or a mapping
    of dotted keys to values); returns a new mapping."""
    data = deep_copy(data)
    items = ([(_dotted(k), v) for k, v in overrides.items()] if isinstance(overrides, dict)
             else [_split_override(o) for o in overrides])
    for key, value in items:
        node = data
        parts = key.split(".")
        for k, part in enumerate(parts[:-1]):
            nxt = node.get(part)
            if nxt is None:
                nxt = node[part] = {}
            elif not isinstance(nxt, dict):
                raise CaseError(f"--set {key}: {'.'.join(parts[:k + 1])} is not a mapping")
            node = nxt
        last = parts[-1]
        for group in ALTERNATIVES:
            if last in group:
                for other in group:
                    if other != last:
                        node.pop(other, None)
        node[last] = value
    return data


def _dotted(key) -> str:
    if not isinstance(key, str) or not DOTTED_KEY.fullmatch(key):
        raise CaseError(one_line(f"override {key!r}: KEY must be a dotted path like particles.spacing"))
    return key


def _split_override(item: str) -> tuple[str, Any]:
    if "=" not in item:
        raise CaseError(one_line(f"--set {item}: expected KEY=VALUE (e.g. --set time.end=10)"))
    key, text = item.split("=", 1)
    key = key.strip()
    if not DOTTED_KEY.fullmatch(key):
        raise CaseError(one_line(f"--set {item}: KEY must be a dotted path like particles.spacing"))
    try:
        value = parse_yaml(text) if text.strip() else None
    except yaml.YAMLError:
        raise CaseError(one_line(f"--set {key}: value '{text}' is not valid YAML")) from None
    return key, value


def deep_copy(d):
    if isinstance(d, dict):
        return {k: deep_copy(v) for k, v in d.items()}
    if isinstance(d, list):
        return [deep_copy(v) for v in d]
    return d

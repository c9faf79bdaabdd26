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
import stat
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
    if isinstance(value, HugeNumber):
        return f"a number of {value.digits} digits"
    if isinstance(value, int) and abs(value) >= 10 ** 15:
        return f"a number of {len(str(abs(value))) if abs(value) < 10 ** 4000 else 'thousands of'} digits"
    if isinstance(value, (int, float)):
        return f"a number ({value})"
    if isinstance(value, str):
        return f"the text {shown(value)}"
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


# --------------------------------------------------------------------------- sane ranges
# Every number of a case is checked against these before anything is computed: beyond them a value
# is a slip of the keyboard, and the arithmetic downstream (areas, squares, counts) overflows.
MAX_COORDINATE = 1e8    # m: any x or y (UTM northings reach 1e7 m)
MIN_EXTENT = 1e-3       # m: the smallest domain (a laboratory flume is centimetres across)
MAX_LEVEL = 1e5         # m: depths, bed and free-surface levels (the deepest ocean is 1.1e4 m)
MAX_SPEED = 1e4         # m/s: velocities (a dam break 1e4 m deep runs at 600 m/s)
MAX_TIME = 1e10         # s: end, step and output times (three centuries)
MAX_DISCHARGE = 1e7     # m^2/s per unit width of an edge
MAX_PARTICLES = 2e7     # particles or nodes of one run
MAX_POLYGON_VERTICES = 10_000   # the walls of a domain are treated edge by edge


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
    if isinstance(v, HugeNumber) or (isinstance(v, int) and abs(v) > 1e300):
        fail(full, f"is too large ({kind_of(v)})")
    if not math.isfinite(v):
        fail(full, f"must be finite, got {v}")
    if integer and not float(v).is_integer():
        fail(full, f"must be a whole number, got {v}")
    if minimum is not None and v < minimum:
        fail(full, f"must be >= {minimum:g}, got {v:g}")
    if exclusive_minimum is not None and v <= exclusive_minimum:
        fail(full, f"must be > {exclusive_minimum:g}, got {v:g}")
    if maximum is not None and v > maximum:
        fail(full, f"must be <= {maximum:g}, got {v:g}")
    return int(v) if integer else float(v)


MAX_NAME = 100   # characters: a case name names its folder and files (<name>_00000.vtu...)


def check_name(name, key: str = "name") -> str:
    """A case name is a safe file name: letters, digits, '_', '-', '.', not hidden, not '.' or '..'."""
    if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z0-9_.\-]+", name):
        fail(key, f"must be a word of letters, digits, '_', '-' or '.', got {kind_of(name)}")
    if name[0] in ".-":
        fail(key, f"must not start with '{name[0]}' (it names the output files and folder), got {shown(name)}")
    if len(name) > MAX_NAME:
        fail(key, f"is {len(name)} characters long; at most {MAX_NAME} (it names the output files)")
    return name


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


def vector(value, path: str, length: int | None = None, bound: float | None = None) -> np.ndarray:
    """A list of finite numbers (of `length`), each within +-`bound` when given."""
    if isinstance(value, bool) or not isinstance(value, (list, tuple)):
        fail(path, f"must be a list of numbers, got {kind_of(value)}")
    for k, x in enumerate(value):
        if isinstance(x, bool) or not isinstance(x, (int, float)):
            fail(path, f"must be a list of numbers, got {kind_of(x)} at position {k}")
        if isinstance(x, HugeNumber) or (isinstance(x, int) and abs(x) > 1e300):
            fail(path, f"position {k} is too large ({kind_of(x)})")
    if length is not None and len(value) != length:
        fail(path, f"must have {length} numbers, got {len(value)}")
    arr = np.asarray(value, dtype=float)
    if not np.all(np.isfinite(arr)):
        fail(path, "must contain finite numbers")
    if bound is not None and arr.size and np.max(np.abs(arr)) > bound:
        k = int(np.argmax(np.abs(arr)))
        fail(path, f"must lie within +-{bound:g}, got {arr[k]:g} at position {k}")
    return arr


def points(value, path: str, min_points: int, bound: float = MAX_COORDINATE) -> np.ndarray:
    """A list of at least `min_points` [x, y] pairs, coordinates within +-`bound`."""
    if not isinstance(value, list) or not value:
        fail(path, f"must be a list of [x, y] pairs, got {kind_of(value)}")
    if len(value) > MAX_VALUES:
        fail(path, f"has {len(value)} points; at most {MAX_VALUES}")
    rows = [vector(p, f"{path}[{k}]", 2, bound) for k, p in enumerate(value)]
    if len(rows) < min_points:
        fail(path, f"needs at least {min_points} points, got {len(rows)}")
    return np.array(rows)


def polygon(value, path: str) -> np.ndarray:
    """A simple polygon of >= 3 distinct vertices (a repeated closing vertex is dropped)."""
    v = points(value, path, 3)
    if len(v) > MAX_POLYGON_VERTICES:
        fail(path, f"has {len(v)} vertices; at most {MAX_POLYGON_VERTICES} (simplify the outline)")
    # "the same vertex" within round-off of the polygon's size (np.isclose's relative tolerance
    # would merge vertices 1 m apart at UTM coordinates)
    tol = 1e-12 * max(float(np.max(np.ptp(v, axis=0))), 1e-300)
    if len(v) > 3 and np.all(np.abs(v[0] - v[-1]) <= tol):
        v = v[:-1]
    elif np.all(np.abs(v[0] - v[-1]) <= tol):
        fail(path, "needs at least 3 distinct vertices")
    dup = np.nonzero(np.all(np.abs(v - np.roll(v, -1, axis=0)) <= tol, axis=1))[0]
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
MAX_FILE_BYTES = 16 * 2 ** 20   # a case or sweep file; the largest bundled one is 2 KB
MAX_NESTING = 32                # mappings and lists inside each other (the bundled cases use 5)
MAX_VALUES = 200_000            # values in one document once its aliases are expanded


class HugeNumber(float):
    """A YAML integer too large for a float: +-inf that remembers how many digits it had, so the
    message names it (`time.end: is too large (a number of 400 digits)`) instead of overflowing."""

    digits: int = 0

    def __new__(cls, sign: int, digits: int):
        value = super().__new__(cls, sign * math.inf)
        value.digits = digits
        return value


class YAMLLimit(yaml.YAMLError):
    """A document beyond the bounds above, or a key given twice: a message and the line it is at."""

    def __init__(self, message: str, mark=None):
        super().__init__(message)
        self.problem, self.problem_mark = message, mark


class _Loader(yaml.SafeLoader):
    """PyYAML's safe loader, bounded: nesting depth, integers that overflow a float, keys given twice
    (checked when the document is composed, with both lines); also reading 1e-3 / 2E5 / 1.0e3 as
    numbers (YAML 1.2), not as text."""

    def __init__(self, stream):
        super().__init__(stream)
        self.depth = 0

    def compose_node(self, parent, index):
        # the composer recurses per level: bound it before Python's own recursion limit is reached
        self.depth += 1
        try:
            if self.depth > MAX_NESTING:
                raise YAMLLimit(f"nested more than {MAX_NESTING} levels deep", self.peek_event().start_mark)
            return super().compose_node(parent, index)
        finally:
            self.depth -= 1

    def construct_yaml_int(self, node):
        text = str(node.value).replace("_", "").lstrip("+-")
        if len(text) > 300 and text.isdigit():    # int() of 4300+ digits raises; 309+ overflow a float
            return HugeNumber(-1 if str(node.value).startswith("-") else 1, len(text))
        value = super().construct_yaml_int(node)
        if abs(value) > 1e300:   # hexadecimal, octal or sexagesimal: as large
            return HugeNumber(1 if value > 0 else -1, len(text))
        return value


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^(?:[-+]?[0-9][0-9_]*(?:\.[0-9_]*)?[eE][-+]?[0-9]+|[-+]?\.[0-9][0-9_]*[eE][-+]?[0-9]+)$"),
    list("-+.0123456789"))
_Loader.add_constructor("tag:yaml.org,2002:int", _Loader.construct_yaml_int)


def _check_document(root) -> None:
    """Keys given twice (both lines named) and the size of the document once aliases are expanded
    (an alias bomb is small on disk and exponential in memory when copied)."""
    sizes: dict[int, int] = {}
    visiting: set[int] = set()

    def size(node, path: str) -> int:
        key = id(node)
        if key in sizes:
            return sizes[key]
        if key in visiting:
            raise YAMLLimit(f"{path or 'the document'}: an alias refers to the value that contains it",
                            node.start_mark)
        visiting.add(key)
        total = 1
        if isinstance(node, yaml.MappingNode):
            seen: dict = {}
            for key_node, value_node in node.value:
                if isinstance(key_node, yaml.ScalarNode) and key_node.tag != "tag:yaml.org,2002:merge":
                    name = key_node.value
                    where = f"{path}.{name}" if path else str(name)
                    if name in seen:
                        raise YAMLLimit(f"{where}: given twice, at line {seen[name] + 1} and line "
                                        f"{key_node.start_mark.line + 1}", key_node.start_mark)
                    seen[name] = key_node.start_mark.line
                else:
                    where = path
                total += size(key_node, where) + size(value_node, where)
        elif isinstance(node, yaml.SequenceNode):
            for k, item in enumerate(node.value):
                total += size(item, f"{path}[{k}]")
        visiting.discard(key)
        sizes[key] = total
        if total > MAX_VALUES:
            raise YAMLLimit(f"{path or 'the document'}: holds more than {MAX_VALUES} values once its aliases are "
                            "expanded", node.start_mark)
        return total

    size(root, "")


def parse_yaml(text: str):
    """YAML text to plain data with the bounded safe loader (no tags that build objects).

    Raises yaml.YAMLError (YAMLLimit for the bounds) on anything it will not read."""
    loader = _Loader(text)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        _check_document(node)
        return loader.construct_document(node)
    except (ValueError, OverflowError, RecursionError, TypeError) as err:  # a scalar PyYAML cannot build
        raise YAMLLimit(f"cannot read a value ({type(err).__name__}: {one_line(err)[:80]})") from None
    finally:
        loader.dispose()


def yaml_problem(err: yaml.YAMLError) -> str:
    """The one-line reason of a YAML error, with its line and column."""
    mark = getattr(err, "problem_mark", None)
    if isinstance(err, YAMLLimit):   # the file is YAML, beyond what a case may hold
        return one_line(err.problem + (f" (line {mark.line + 1})" if mark is not None and "line" not in err.problem
                                       else ""))
    where = f"at line {mark.line + 1}, column {mark.column + 1}: " if mark else ""
    problem = getattr(err, "problem", None) or "invalid YAML"
    context, cmark = getattr(err, "context", None), getattr(err, "context_mark", None)
    if context and cmark is not None and mark is not None and cmark.line != mark.line:
        problem += f" ({context} opened at line {cmark.line + 1}, column {cmark.column + 1})"
    return one_line(f"{where}{problem}")


def input_file(path: Path, key: str, what: str = "file") -> Path:
    """`path` must be a regular file (not a FIFO that blocks, a device that never ends, a folder)."""
    path = Path(path)
    try:
        info = path.stat()
    except FileNotFoundError:
        fail(key, f"no such {what}: {path}")
    except OSError as err:
        fail(key, f"{path}: cannot read ({err.strerror})")
    if not stat.S_ISREG(info.st_mode):
        kind = ("a folder" if stat.S_ISDIR(info.st_mode) else "a FIFO (named pipe)" if stat.S_ISFIFO(info.st_mode)
                else "a device" if stat.S_ISCHR(info.st_mode) or stat.S_ISBLK(info.st_mode) else
                "a socket" if stat.S_ISSOCK(info.st_mode) else "not a regular file")
        fail(key, f"{path}: must be a regular file, got {kind}")
    return path


def load_yaml(path: Path) -> dict:
    """Read a case or sweep file into a mapping; unreadable or non-YAML files are CaseErrors."""
    path = Path(path)
    try:
        info = path.stat()
    except FileNotFoundError:
        raise CaseError(f"{path}: no such case file") from None
    except OSError as err:
        raise CaseError(f"{path}: cannot read ({err.strerror})") from None
    if not stat.S_ISREG(info.st_mode):
        kind = "a folder" if stat.S_ISDIR(info.st_mode) else "a FIFO, device or socket"
        raise CaseError(f"{path}: a case file must be a regular file, got {kind}")
    if info.st_size > MAX_FILE_BYTES:
        raise CaseError(f"{path}: {info.st_size / 2 ** 20:.0f} MB is too large for a case file "
                        f"(at most {MAX_FILE_BYTES // 2 ** 20} MB)")
    try:
        text = path.read_text()
    except OSError as err:
        raise CaseError(f"{path}: cannot read ({err.strerror})") from None
    except UnicodeDecodeError as err:
        raise CaseError(f"{path}: not a text file (byte {err.start} is not UTF-8)") from None
    try:
        data = parse_yaml(text)
    except YAMLLimit as err:
        raise CaseError(f"{path.name}: {yaml_problem(err)}") from None
    except yaml.YAMLError as err:
        raise CaseError(one_line(f"{path.name}: not valid YAML {yaml_problem(err)}")) from None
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
        raise CaseError(f"override {shown(repr(key))}: KEY must be a dotted path like particles.spacing")
    return key


def shown(text: str, limit: int = 40) -> str:
    """User text quoted in a message: one line, long text cut."""
    text = one_line(text)
    return f"'{text if len(text) <= limit else text[:limit - 3] + '...'}'"


def _split_override(item: str) -> tuple[str, Any]:
    if not isinstance(item, str) or "=" not in item:
        raise CaseError(f"--set: expected KEY=VALUE, got {shown(str(item))} (e.g. --set time.end=10)")
    key, text = item.split("=", 1)
    key = key.strip()
    if not DOTTED_KEY.fullmatch(key):
        raise CaseError(f"--set: KEY must be a dotted path like particles.spacing, got {shown(key)}")
    try:
        value = parse_yaml(text) if text.strip() else None
    except YAMLLimit as err:
        raise CaseError(f"--set {key}: {yaml_problem(err)}") from None
    except yaml.YAMLError:
        raise CaseError(f"--set {key}: value {shown(text)} is not valid YAML") from None
    return key, value


def deep_copy(d):
    if isinstance(d, dict):
        return {k: deep_copy(v) for k, v in d.items()}
    if isinstance(d, list):
        return [deep_copy(v) for v in d]
    return d

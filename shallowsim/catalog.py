"""The bundled cases: the case files shipped inside the package (`shallowsim/cases/`).

`resolve` turns what a user types (a path, or a bundled case's name with or without .yaml)
into a case file; `bundled` lists them with their one-line descriptions.
"""
from __future__ import annotations

import os
from pathlib import Path

import yaml

from .errors import CaseError


def cases_dir() -> Path:
    """$SHALLOWSIM_CASES when set (tests, a site's own catalogue), else the package's cases folder."""
    env = os.environ.get("SHALLOWSIM_CASES")
    return Path(env) if env else Path(__file__).resolve().parent / "cases"


def resolve(name: str | Path) -> Path:
    """A path to a case file, or the name of a bundled case (with or without .yaml)."""
    path = Path(name)
    if path.exists():
        return path
    for candidate in (cases_dir() / str(name), cases_dir() / f"{name}.yaml"):
        if candidate.exists():
            return candidate
    raise CaseError(f"{name}: no such case file or bundled case (see `shallowsim cases`)")


def bundled() -> list[tuple[str, str]]:
    """(name, first line of the description) of every bundled case, by name."""
    out = []
    for f in sorted(cases_dir().glob("*.yaml")):
        try:
            data = yaml.safe_load(f.read_text()) or {}
        except (yaml.YAMLError, OSError):
            data = {}
        desc = str(data.get("description", "") if isinstance(data, dict) else "").strip().splitlines()
        out.append((f.stem, desc[0] if desc else ""))
    return out

import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))


@pytest.fixture
def cases_dir():
    return ROOT / "shallowsim" / "cases"


def run_case(case_name_or_path, overrides=(), method=None):
    """Run a case without writing files; returns (case, prepared, loop result, initial water volume)."""
    from shallowsim.case import load_case
    from shallowsim.integrate import run_loop
    from shallowsim import simulation

    case = load_case(str(case_name_or_path), list(overrides), method)
    prepared = simulation.prepare(case)
    initial_volume = prepared.state.total_volume
    result = run_loop(prepared.state, prepared.method, case.time, g=case.g, manning=case.manning,
                      on_output=lambda s: None)
    return case, prepared, result, initial_volume


def run_in_memory(case_name_or_path, overrides=(), method=None):
    """Run a case without writing files; returns (case, prepared, loop result)."""
    return run_case(case_name_or_path, overrides, method)[:3]

"""Property-based tests (issue 14, item 8): the bundled cases mutated at random — wrong types,
extreme numbers, deleted, added and duplicated keys — are accepted or refused with one line naming
a key, never a traceback.

* input layer: `parse_case` returns a Case or raises CaseError (one line), nothing else;
* `check` level: an accepted case of modest size also seeds and initialises (`prepare`) without error;
* run level: an accepted small case runs a few steps: completed, or failed with a message naming
  the step (a numerical failure is exit 1, with its one line);
* the command line: `shallowsim check` on the mutated file exits 0 or 2, one line on 2.

The default suite draws a fixed set of examples (derandomized, so a failure reproduces); the slow
suite draws many more at random. Runs are capped in size, so every example is short.
"""
from __future__ import annotations

import copy
import math

import pytest
import yaml
from click.testing import CliRunner
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from shallowsim import simulation
from shallowsim.case import CaseError, parse_case
from shallowsim.catalog import bundled, cases_dir
from shallowsim.cli import main
from shallowsim.integrate import run_loop

CASES = {name: yaml.safe_load((cases_dir() / f"{name}.yaml").read_text()) for name, _ in bundled()}
PREPARE_LIMIT = 5_000       # particles: seeding larger mutated cases is left to the slow suite
SLOW_PREPARE_LIMIT = 20_000
RUN_LIMIT = 3_000

HOSTILE_NUMBERS = [0, -0.0, -1, 1e-320, 1e-300, -1e-9, 1e308, -1e308, float("inf"), float("-inf"), float("nan"),
                   10 ** 400, -(10 ** 400), 2 ** 63, 2 ** 31, 0.5, 3, 1e9, 1e6, 1e-6]
HOSTILE_VALUES = st.one_of(
    st.sampled_from(HOSTILE_NUMBERS),
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(min_value=-(10 ** 30), max_value=10 ** 30),
    st.booleans(), st.none(),
    st.text(max_size=30), st.sampled_from(["", " ", "x" * 500, "1e3", "nan", "../..", "sph", "nvm", "free"]),
    st.lists(st.sampled_from(HOSTILE_NUMBERS), max_size=5),
    st.lists(st.lists(st.sampled_from(HOSTILE_NUMBERS), min_size=2, max_size=2), max_size=6),
    st.dictionaries(st.sampled_from(["type", "value", "x", "y", "edges", "kind"]), st.sampled_from(HOSTILE_NUMBERS),
                    max_size=3),
    st.recursive(st.integers(-3, 3), lambda inner: st.lists(inner, max_size=3), max_leaves=10),
)


def paths(node, prefix=()):
    """Every (path, value) inside a nested mapping/list, the root excluded."""
    out = []
    items = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else ()
    for key, value in items:
        out.append((prefix + (key,), value))
        out += paths(value, prefix + (key,))
    return out


def at(data, path):
    for key in path[:-1]:
        data = data[key]
    return data


@st.composite
def mutated_case(draw):
    name = draw(st.sampled_from(sorted(CASES)))
    data = copy.deepcopy(CASES[name])
    for _ in range(draw(st.integers(1, 3))):
        where = paths(data)
        kind = draw(st.sampled_from(["replace", "replace", "delete", "add", "wrap", "scale", "scale"]))
        if not where:
            break
        path, value = draw(st.sampled_from(where))
        parent = at(data, path)
        if kind == "replace":
            parent[path[-1]] = draw(HOSTILE_VALUES)
        elif kind == "delete":
            if isinstance(parent, dict):
                del parent[path[-1]]
            elif len(parent) > 0:
                parent.pop(path[-1])
        elif kind == "add" and isinstance(parent, dict):
            parent[draw(st.sampled_from(["extra", "Time", "spacing", "count", "1", "name"]))] = draw(HOSTILE_VALUES)
        elif kind == "wrap":   # a right value in the wrong shape
            parent[path[-1]] = draw(st.sampled_from([[value], {"value": value}, str(value)]))
        elif kind == "scale" and isinstance(value, (int, float)) and not isinstance(value, bool):
            # a plausible value out of its usual range: more of these pass the input layer and reach the solver
            parent[path[-1]] = value * draw(st.sampled_from([0.0, -1.0, 1e-3, 0.1, 0.5, 2.0, 10.0, 1e3]))
    data["name"] = data.get("name", "m") if not isinstance(data.get("name"), str) or len(data.get("name", "")) < 60 \
        else data["name"][:60]
    return name, data


def accepted_or_refused(data):
    """parse_case either validates or raises a one-line CaseError; any other exception fails the test."""
    try:
        return parse_case(data)
    except CaseError as err:
        message = str(err)
        assert message and "\n" not in message and "Traceback" not in message
        assert message.split(":", 1)[0].strip(), message   # it names something
        return None


FAST = settings(max_examples=80, derandomize=True, deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


@FAST
@given(mutated_case())
def test_mutated_cases_are_accepted_or_refused_in_one_line(example):
    _, data = example
    accepted_or_refused(data)


@settings(max_examples=25, derandomize=True, deadline=None, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(mutated_case())
def test_accepted_mutations_seed_without_error(example):
    _, data = example
    case = accepted_or_refused(data)
    if case is None or case.memory.particles > PREPARE_LIMIT:
        return
    prepared = simulation.prepare(case)           # what `check` does next: no exception allowed
    assert prepared.state.n > 0
    dt = simulation.first_dt(prepared)
    assert math.isfinite(dt) and dt > 0


@settings(max_examples=15, derandomize=True, deadline=None, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(mutated_case())
def test_accepted_small_mutations_run_a_few_steps(example):
    _, data = example
    case = accepted_or_refused(data)
    if case is None or case.memory.particles > RUN_LIMIT:
        return
    prepared = simulation.prepare(case)
    dt = simulation.first_dt(prepared)
    case.time.end = min(case.time.end, 3 * dt)     # a few steps of it
    case.time.output_list, case.time.output_interval = None, case.time.end
    result = run_loop(prepared.state, prepared.method, case.time, g=case.g, manning=case.manning,
                      on_output=lambda s: None)
    assert result.status == "completed" or (result.status == "failed" and result.message.startswith("step ")), \
        result.message


@st.composite
def mutated_text(draw):
    """YAML text of a bundled case with a line duplicated, a key renamed, text inserted or cut."""
    name = draw(st.sampled_from(sorted(CASES)))
    lines = (cases_dir() / f"{name}.yaml").read_text().splitlines()
    kind = draw(st.sampled_from(["duplicate", "cut", "insert", "truncate", "indent"]))
    k = draw(st.integers(0, len(lines) - 1))
    if kind == "duplicate":
        lines.insert(k + 1, lines[k])
    elif kind == "cut":
        del lines[k]
    elif kind == "insert":
        lines.insert(k, draw(st.sampled_from(["&a x: [*a]", "- 1", ": :", "{", "x: !!python/object:os.system 1",
                                              "time: {end: 1e400}", "  end: " + "9" * 400, "\t- tab"])))
    elif kind == "truncate":
        lines = lines[:k]
    else:
        lines[k] = "   " + lines[k]
    return "\n".join(lines) + "\n"


@settings(max_examples=25, derandomize=True, deadline=None, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(text=mutated_text())
def test_check_on_mutated_files_exits_0_or_2(tmp_path_factory, text):
    path = tmp_path_factory.mktemp("m") / "case.yaml"
    path.write_text(text)
    data = None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError:
        pass
    small = isinstance(data, dict) and isinstance(data.get("particles"), dict)
    args = ["check", str(path)] + (["--set", "particles.count=400"] if small else [])
    result = CliRunner().invoke(main, args)
    assert result.exit_code in (0, 2), (result.exit_code, result.output, result.exception)
    assert "Traceback" not in result.output
    if result.exit_code == 2:
        lines = result.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr


@pytest.mark.slow
@settings(max_examples=2000, deadline=None, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(mutated_case())
def test_many_random_mutations(example):
    _, data = example
    case = accepted_or_refused(data)
    if case is not None and case.memory.particles <= SLOW_PREPARE_LIMIT:
        simulation.prepare(case)

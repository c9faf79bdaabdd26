"""The references a sweep can name: bump steady flows, the cached radial solution, and their norms."""
import math

import numpy as np
import pytest

from shallowsim import analysis, reference
from shallowsim.case import CaseError, load_case
from shallowsim.reference import BUMP_FLOWS, bump_steady

G = 9.81
X = np.linspace(0.0, 25.0, 5001)


def _head(sol, g=G):
    return sol.velocity ** 2 / (2 * g) + sol.depth + sol.bed


def _momentum(q, h, g=G):
    return q * q / h + 0.5 * g * h * h


@pytest.mark.parametrize("flow", list(BUMP_FLOWS))
def test_bump_discharge_is_constant(flow):
    sol = bump_steady(X, flow)
    assert np.allclose(sol.depth * sol.velocity, BUMP_FLOWS[flow]["discharge"], rtol=1e-13)
    assert np.all(sol.depth > 0)


def test_bump_bed_is_the_spec_parabola():
    sol = bump_steady(X, "subcritical")
    inside = (X > 8) & (X < 12)
    assert np.allclose(sol.bed[inside], 0.2 - 0.05 * (X[inside] - 10) ** 2)
    assert np.all(sol.bed[~inside] == 0)


def test_bump_subcritical_keeps_one_head_and_stays_subcritical():
    sol = bump_steady(X, "subcritical")
    assert sol.regime == "subcritical" and math.isnan(sol.jump_position)
    assert np.allclose(_head(sol), _head(sol)[0], rtol=1e-12)
    assert np.all(sol.depth > sol.critical_depth)
    assert sol.depth[-1] == pytest.approx(2.0, rel=1e-12)          # the imposed outflow depth
    assert np.argmin(sol.depth) == np.argmin(np.abs(X - 10))        # lowest over the crest


def test_bump_transcritical_is_critical_at_the_crest():
    sol = bump_steady(X, "transcritical")
    q = 1.53
    hc = (q * q / G) ** (1 / 3)
    assert sol.regime == "transcritical" and math.isnan(sol.jump_position)
    assert sol.critical_depth == pytest.approx(hc, rel=1e-14)
    assert bump_steady([10.0], "transcritical").depth[0] == pytest.approx(hc, rel=1e-10)
    assert np.allclose(_head(sol), 1.5 * hc + 0.2, rtol=1e-11)        # Bernoulli head set by the crest
    assert np.all(sol.depth[X < 9.99] > hc) and np.all(sol.depth[X > 10.01] < hc)


def test_bump_shock_jump_position_and_momentum_continuity():
    sol = bump_steady(X, "shock")
    q = 0.18
    hc = (q * q / G) ** (1 / 3)
    assert sol.regime == "shock"
    assert sol.jump_position == pytest.approx(11.666, abs=0.005)
    assert bump_steady([10.0], "shock").depth[0] == pytest.approx(hc, rel=1e-10)
    up, down = X < sol.jump_position, X > sol.jump_position
    assert np.allclose(_head(sol)[up], sol.head_upstream, rtol=1e-11)
    assert np.allclose(_head(sol)[down], sol.head_downstream, rtol=1e-11)
    assert sol.depth[-1] == pytest.approx(0.33, rel=1e-12)
    left = bump_steady([sol.jump_position - 1e-9], "shock").depth[0]
    right = bump_steady([sol.jump_position + 1e-9], "shock").depth[0]
    assert left < hc < right                                          # super- to subcritical
    assert _momentum(q, left) == pytest.approx(_momentum(q, right), rel=1e-7)


def test_bump_unknown_flow():
    with pytest.raises(ValueError, match="unknown bump flow"):
        bump_steady(X, "supercritical")


def test_radial_reference_is_computed_once_and_cached(tmp_path, monkeypatch):
    monkeypatch.setattr(reference, "_RADIAL_MEMORY", {})
    calls = []
    real = reference.radial_dambreak
    monkeypatch.setattr(reference, "radial_dambreak", lambda *a, **k: calls.append(a) or real(*a, **k))
    args = (0.5, 2.5, 2.5, 0.5, 30.0)
    a = reference.radial_dambreak_cached(*args, cells=400, cache_dir=tmp_path)
    b = reference.radial_dambreak_cached(*args, cells=400, cache_dir=tmp_path)
    assert a is b and len(calls) == 1
    assert len(list(tmp_path.glob("radial_*.npz"))) == 1
    monkeypatch.setattr(reference, "_RADIAL_MEMORY", {})                # a new process: read from the file
    c = reference.radial_dambreak_cached(*args, cells=400, cache_dir=tmp_path)
    assert len(calls) == 1 and np.array_equal(c.depth, a.depth) and c.t == a.t


def test_case_reference_radial_and_bump(cases_dir):
    case = load_case(cases_dir / "cylindrical_sph.yaml", ["reference=radial"])
    assert case.reference.kind == "radial"
    assert case.reference.params["center"] == [0.0, 0.0]
    assert (case.reference.params["radius"], case.reference.params["inside"],
            case.reference.params["outside"]) == (2.5, 2.5, 0.5)
    with pytest.raises(CaseError, match="radial needs initial.depth of type column"):
        load_case(cases_dir / "dambreak_channel_sph.yaml", ["reference=radial"])
    with pytest.raises(CaseError, match="reference.discharge: is required for bump"):
        load_case(cases_dir / "dambreak_channel_sph.yaml", ["reference=bump"])
    bump = load_case(cases_dir / "dambreak_channel_sph.yaml", ["reference={type: bump, flow: shock}"])
    assert bump.reference.params["discharge"] == 0.18 and bump.reference.params["downstream"] == 0.33


def test_norms_and_reference_depth(cases_dir):
    e = np.array([1.0, -2.0, 0.0, 1.0])
    n = analysis.norms(e, [1, 1, 1, 1])
    assert n == {"L1": 1.0, "L2": pytest.approx(math.sqrt(1.5)), "Linf": 2.0}
    x = np.linspace(0, 1, 11)
    assert analysis.trapezoid_weights(x).sum() == pytest.approx(1.0)
    case = load_case(cases_dir / "dambreak_channel_sph.yaml",
                     ["reference={type: bump, flow: transcritical}", "bed={type: bump}"])
    pts = np.column_stack([X, np.zeros_like(X)])
    assert np.allclose(analysis.reference_depth(case, 1.0, pts),
                       bump_steady(X, dict(BUMP_FLOWS["transcritical"], length=1000.0)).depth)


def test_summary_errors_against_radial(cases_dir):
    """A short cylindrical SPH run: the radial norms are finite, and E1 is well below 1."""
    from conftest import run_in_memory
    case, prep, result = run_in_memory("cylindrical_sph", ["particles.count=2500", "time.end=0.4",
                                                           "time.output_times=[0.4]", "reference=radial"])
    assert result.status == "completed"
    errors = analysis.reference_errors(case, prep.method, prep.state)
    assert errors["reference"] == "radial"
    assert 0 < errors["E1"] < 0.8 and 0 < errors["L1"] < errors["L2"] < errors["Linf"]
    assert errors["ray_spread"] < 0.2

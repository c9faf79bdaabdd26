"""SPH dam breaks against Stoker's solution (issue 2 thresholds)."""
import numpy as np
import pytest

from conftest import run_case, run_in_memory
from shallowsim.analysis import observed_order, reference_errors


def e1_1d(count, *extra):
    case, prep, result, initial_volume = run_case("dambreak_1d_sph", [f"particles.count={count}",
                                                                     "time.output_interval=30", *extra])
    assert result.status == "completed", result.message
    errors = reference_errors(case, prep.method, prep.state)
    assert prep.state.total_volume == pytest.approx(initial_volume, rel=1e-12)
    # fitted masses hold the cells' water over the lattice's kernel sum (the depths carry 5500 m^2)
    assert prep.state.total_volume * prep.method.lattice_sum == pytest.approx(5500.0, rel=1e-4)
    return errors["E1_axis"]


def test_1d_default_meets_threshold_and_converges():
    counts = [250, 500, 1000]   # 2000 (E1 0.00084) costs as much again; the README table has it
    errors = [e1_1d(n) for n in counts]
    assert errors[2] <= 0.02                      # 1000 particles (measured 0.0046)
    assert all(b < a for a, b in zip(errors, errors[1:]))
    order = observed_order(1000.0 / np.array(counts), errors)
    assert order >= 0.5                           # measured 0.78


def test_1d_riemann_viscosity_also_meets_threshold():
    assert e1_1d(1000, "sph.viscosity=riemann") <= 0.02   # measured 0.0128


def test_1d_source_scheme_is_reproduced():
    """The source's literal scheme (fixed l = 2 dx, truncated Gaussian, form 5.38) stays near E1 = 0.1
    and does not converge: the figure SPEC §2 reports, kept selectable for reproduction."""
    coarse, fine = e1_1d(500, "sph.preset=source", "sph.correction=none"), \
        e1_1d(1000, "sph.preset=source", "sph.correction=none")
    assert 0.05 < fine < 0.15
    assert fine > 0.9 * coarse


def test_2d_channel_axis_error_and_symmetry():
    case, prep, result = run_in_memory("dambreak_channel_sph", ["time.output_interval=30"])
    assert result.status == "completed", result.message
    assert abs(prep.state.n - 10080) <= 0.02 * 10080   # graded at the dam: rows per column round
    errors = reference_errors(case, prep.method, prep.state)
    assert errors["E1_axis"] <= 0.04                       # measured 0.015
    assert errors["cross_channel_deviation"] <= 0.02       # measured 0.003
    # closed domain: the water volume is the sum of fixed particle volumes
    lo, hi = case.domain.bounds
    assert np.all(prep.state.position >= lo - 1e-9) and np.all(prep.state.position <= hi + 1e-9)


def test_cylindrical_axisymmetry_polar_beats_square():
    """Depth along the 0 and 45 degree rays at t = 1.5 s: the polar layout keeps the symmetry best."""
    spread = {}
    for layout in ("square", "polar"):
        case, prep, result = run_in_memory("cylindrical_sph", ["particles.count=10000", f"particles.layout={layout}",
                                                               "time.end=1.5", "time.output_interval=1.5"])
        assert result.status == "completed"
        r = np.linspace(0.0, 15.0, 600)
        ray0 = prep.method.sample_depth(prep.state, np.column_stack([r, 0 * r]))
        ray45 = prep.method.sample_depth(prep.state, np.column_stack([r, r]) / np.sqrt(2))
        spread[layout] = np.trapezoid(np.abs(ray0 - ray45), r) / np.trapezoid(np.abs(ray0 - 0.5), r)
    assert spread["polar"] < 0.03          # measured 0.011
    assert spread["square"] < 0.08         # measured 0.053
    assert spread["polar"] < spread["square"]

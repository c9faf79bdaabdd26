"""Lake at rest over the strongly varying bed of the stagnation case (SPEC §5): the C-property."""
import numpy as np

from conftest import run_in_memory


def test_lake_at_rest_1d_stays_at_rest_200s():
    case, prep, result = run_in_memory("stagnation", ["domain.interval=[0,1500]"])
    assert result.status == "completed"
    state = prep.state
    assert prep.method.momentum == "balanced"
    assert np.max(state.speed) <= 1e-10                      # measured 7e-14 m/s
    assert np.max(np.abs(state.free_surface - 21.0)) <= 1e-10  # measured 1.4e-14 m


def test_lake_at_rest_2d_channel():
    case, prep, result = run_in_memory("stagnation", ["time.end=40", "particles.spacing=5"])
    assert result.status == "completed"
    state = prep.state
    assert np.max(state.speed) <= 1e-10
    assert np.max(np.abs(state.free_surface - 21.0)) <= 1e-10


def test_without_mass_fit_the_lake_moves():
    """The fit is what makes it exact: with plain cell volumes the kernel smooths the depth over the
    bed's kinks and the lake starts out of balance (this guards the test above from passing vacuously)."""
    case, prep, result = run_in_memory("stagnation", ["domain.interval=[0,1500]", "sph.initial_mass=area",
                                                      "time.end=20"])
    assert np.max(np.abs(prep.state.free_surface - 21.0)) > 1e-3

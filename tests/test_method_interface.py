"""The method interface is enough for a third method: a toy registered from outside the package runs
through the case layer, the time loop, the outputs, the analysis, the CLI and the Python API.

The toy is a 1D Lagrangian finite-difference scheme: particle i stands for the interval between
the midpoints to its neighbours (walls mirror the end particles), depth h_i = V_i / length_i,
a_i = -g (eta_{i+1} - eta_{i-1}) / (x_{i+1} - x_{i-1}) plus an optional linear viscosity. It keeps
a lake at rest exactly (eta constant gives a zero difference) and carries its own per-particle
array (`cell_length`) through the state.
"""
from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np
import pytest
from click.testing import CliRunner

import shallowsim
from shallowsim.cli import main
from shallowsim.errors import CaseError
from shallowsim.method import Method, MethodSpec, method_names, register, unregister
from shallowsim.validation import fail, option_choice, option_number


@dataclass
class ToyParameters:
    viscosity: float = option_number(0.5, minimum=0.0, maximum=10.0, help="linear viscosity, x c dx")
    ends: str = option_choice("mirror", ("mirror",))


class ToySolver(Method):
    name = "toy1d"

    def __init__(self, params: ToyParameters, domain, bed, g: float):
        self.params, self.domain, self.bed, self.g = params, domain, bed, g
        self.evaluations = 0

    def _lengths(self, x):
        a, b = self.domain.vertices[0, 0], self.domain.vertices[1, 0]
        padded = np.concatenate([[2 * a - x[0]], x, [2 * b - x[-1]]])   # walls mirror the end particles
        return 0.5 * (padded[2:] - padded[:-2]), padded

    def initialise(self, state):
        state.declare("cell_length", self._lengths(state.position[:, 0])[0], fill=np.nan)
        state.depth[:] = state.volume / state.arrays["cell_length"]

    def accelerations(self, state, velocity):
        self.evaluations += 1
        x = state.position[:, 0]
        length, padded = self._lengths(x)
        state.arrays["cell_length"][:] = length
        state.depth[:] = state.volume / length
        state.bed[:] = self.bed(state.position)
        eta = np.concatenate([[0.0], state.depth + state.bed, [0.0]])
        eta[0], eta[-1] = eta[1], eta[-2]
        u = np.concatenate([[-velocity[0, 0]], velocity[:, 0], [-velocity[-1, 0]]])
        c = np.sqrt(self.g * state.depth)
        acc = np.zeros_like(state.position)
        acc[:, 0] = -self.g * (eta[2:] - eta[:-2]) / (padded[2:] - padded[:-2])
        acc[:, 0] += self.params.viscosity * c * (u[2:] - 2 * u[1:-1] + u[:-2]) / length
        return acc

    def stable_dt(self, state, cfl):
        return cfl * float(np.min(state.arrays["cell_length"])) / float(np.max(np.sqrt(self.g * state.depth)
                                                                              + np.abs(state.velocity[:, 0])))

    def sample_depth(self, state, points):
        return np.interp(points[:, 0], state.position[:, 0], state.depth, left=0.0, right=0.0)


class ToySpec(MethodSpec):
    name = "toy1d"
    description = "a 1D finite-difference toy that proves the method interface"
    parameters = ToyParameters

    def check_case(self, case):
        if case.dim != 1:
            fail("method", "toy1d solves 1D cases only")

    def build(self, case):
        return ToySolver(case.parameters, case.domain, case.bed, case.g)


@pytest.fixture
def toy():
    spec = register(ToySpec())
    yield spec
    unregister(spec.name)


def test_registered_method_is_listed_and_validated(toy):
    assert "toy1d" in method_names() and {"sph", "nvm"} <= set(method_names())
    case = shallowsim.load_case("dambreak_1d_sph", {"toy1d.viscosity": 1.0, "particles.count": 100}, "toy1d")
    assert case.method == "toy1d" and case.parameters == ToyParameters(viscosity=1.0)
    with pytest.raises(CaseError, match=r"^toy1d.viscosty: unknown key \(did you mean 'viscosity'\?\)$"):
        shallowsim.load_case("dambreak_1d_sph", {"toy1d.viscosty": 1.0}, "toy1d")
    with pytest.raises(CaseError, match=r"^toy1d.viscosity: must be <= 10, got 11$"):
        shallowsim.load_case("dambreak_1d_sph", {"toy1d.viscosity": 11}, "toy1d")
    with pytest.raises(CaseError, match=r"^method: toy1d solves 1D cases only$"):   # its own case check
        shallowsim.load_case("dambreak_channel_sph", method="toy1d")


def test_toy_keeps_a_lake_at_rest_and_its_own_arrays(toy):
    """The stagnation bed (kinks of every size): eta stays 21 m to round-off, the volume is exact."""
    case = shallowsim.load_case("stagnation", {"time.end": 20, "particles.spacing": 5, "domain.interval": [0, 1500]},
                                "toy1d")
    result = shallowsim.run(case)
    s = result.summary
    assert s.completed and s.steps > 50 and s.errors["reference"] == "lake_at_rest"
    assert s.errors["max_speed"] < 1e-11 and s.errors["max_free_surface_deviation"] < 1e-11
    assert s.volume_relative_change == 0.0
    lengths = result.state.arrays["cell_length"]
    assert len(lengths) == result.state.n and lengths.sum() == pytest.approx(1500.0, rel=1e-12)
    assert s.settings["toy1d"] == {"viscosity": 0.5, "ends": "mirror"}


def test_toy_dam_break_through_the_cli(toy, tmp_path):
    """The whole chain: `shallowsim run --method toy1d` writes the series and a summary with the error
    against Stoker, which a scheme with the wrong sign or scale of the pressure gradient would fail."""
    out = tmp_path / "toy"
    result = CliRunner().invoke(main, ["run", "dambreak_1d_sph", "--method", "toy1d", "--quiet", "--out", str(out),
                                       "--set", "particles.count=400", "--set", "time.end=20",
                                       "--set", "time.output_interval=10"])
    assert result.exit_code == 0, result.output
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "completed" and summary["method"] == "toy1d"
    assert summary["errors"]["E1_axis"] < 0.15   # measured 0.12; with the gradient halved 0.23
    assert (out / "dambreak_1d_sph.pvd").exists() and not (out / "dambreak_1d_sph_cells.pvd").exists()
    checked = CliRunner().invoke(main, ["check", "dambreak_1d_sph", "--method", "toy1d"])
    assert checked.exit_code == 0 and "toy1d: viscosity 0.5, ends mirror" in checked.output


def test_particles_added_and_removed_keep_the_methods_arrays_in_step(toy):
    case = shallowsim.load_case("dambreak_1d_sph", {"particles.count": 10}, "toy1d")
    prepared = shallowsim.api.prepare(case)
    state = prepared.state
    state.declare("tag", np.arange(state.n) * 10, fill=-1)
    state.take(np.array([9, 0, 5]))                     # drop and reorder
    assert list(state.particle_id) == [9, 0, 5] and list(state.arrays["tag"]) == [90, 0, 50]
    assert np.allclose(state.arrays["cell_length"], 100.0)
    state.append(np.zeros((2, 2)), np.zeros((2, 2)), np.ones(2), np.ones(2), np.zeros(2), [20, 21], 0, tag=[7, 8])
    assert list(state.arrays["tag"]) == [90, 0, 50, 7, 8] and np.isnan(state.arrays["cell_length"][-1])
    with pytest.raises(ValueError, match="no such particle array"):
        state.append(np.zeros((1, 2)), np.zeros((1, 2)), np.ones(1), np.ones(1), np.zeros(1), [30], 0, nosuch=[1])

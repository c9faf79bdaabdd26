"""Characteristic boundary states of open edges (shallowsim.boundaries)."""
import math

import numpy as np
import pytest

from shallowsim.boundaries import OpenEdge, inflow_state, outflow_state

G = 9.81


@pytest.mark.parametrize("depth, velocity", [(2.0, 1.0), (0.5, 0.3), (1.0, 2.5)])
def test_inflow_reproduces_a_uniform_subcritical_state(depth, velocity):
    """Interior already in the state q imposes: the edge state is that state (J- matched)."""
    outgoing = velocity - 2 * math.sqrt(G * depth)
    h, u = inflow_state(depth * velocity, outgoing, G)
    assert h == pytest.approx(depth, rel=1e-12) and u == pytest.approx(velocity, rel=1e-12)


def test_inflow_depth_follows_the_interior_invariant():
    """A deeper interior (smaller J-) gives a deeper, slower edge state carrying the same q."""
    q = 1.5
    h1, u1 = inflow_state(q, 0.5 - 2 * math.sqrt(G * 1.0), G)
    h2, u2 = inflow_state(q, 0.5 - 2 * math.sqrt(G * 2.0), G)
    assert h2 > h1 and h1 * u1 == pytest.approx(q) and h2 * u2 == pytest.approx(q)
    assert u1 < math.sqrt(G * h1) and u2 < math.sqrt(G * h2)   # the subcritical branch


def test_supercritical_inflow_imposes_depth_and_discharge():
    h, u = inflow_state(5.0, -1.0, G, imposed_depth=0.5)   # u = 10 m/s > c = 2.2 m/s
    assert (h, u) == (0.5, 10.0)


def test_outflow_states():
    # subcritical, leaving through an edge whose inward normal is -x: u_n = -u
    depth, u = 1.0, 0.8
    h, un = outflow_state(depth, -u, G, imposed_depth=1.0)
    assert h == 1.0 and un == pytest.approx(-u, rel=1e-12)
    # a lower imposed depth accelerates the flow out (J- conserved)
    h, un = outflow_state(depth, -u, G, imposed_depth=0.8)
    assert un - 2 * math.sqrt(G * h) == pytest.approx(-u - 2 * math.sqrt(G * depth), rel=1e-12) and un < -u
    # free, or supercritical: the interior passes
    assert outflow_state(depth, -u, G, None) == (depth, -u)
    assert outflow_state(0.1, -5.0, G, imposed_depth=2.0) == (0.1, -5.0)


def test_hydrograph_volume_is_exact_for_the_linear_table():
    edge = OpenEdge(0, "inflow", hydrograph=np.array([[0.0, 0.0], [10.0, 2.0], [20.0, 2.0]]))
    assert edge.discharge_at(25.0) == 2.0
    assert edge.inflow_volume(5.0, 15.0) == pytest.approx(0.5 * (1 + 2) * 5 + 2 * 5, rel=1e-14)


def test_zero_inflow_is_still_water_at_the_interior_depth():
    h, u = inflow_state(0.0, -2 * math.sqrt(G * 1.5), G)
    assert h == pytest.approx(1.5, rel=1e-14) and u == 0.0

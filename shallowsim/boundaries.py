"""Open boundary edges: what an inflow or outflow edge imposes, by characteristic theory.

A boundary edge with inward unit normal n sees the normal velocity u_n = u . n and the wave
speed c = sqrt(g h). Along the characteristics dx/dt = u_n -+ c (along n) the Riemann
invariants J-+ = u_n -+ 2c are carried. Those with a negative speed leave the domain and
their invariant comes from the interior; the others must be imposed. Subcritical, only
u_n - c < 0 leaves, so J- = u_n - 2c is always the interior's:

- inflow, subcritical (0 < u_n < c): the discharge q = h u_n is imposed, h solves
  q / h - 2 sqrt(g h) = J-.
- inflow, supercritical (u_n > c): nothing leaves; q and the depth are both imposed.
- outflow, subcritical (-c < u_n < 0): the depth is imposed, u_n = J- + 2 sqrt(g h).
- outflow, supercritical (u_n < -c) or `free`: everything leaves; the interior state is copied.

`inflow_state` and `outflow_state` are pure; `OpenEdges` holds, for each open edge, its frame
and the boundary state the methods' buffers carry (sph/buffers.py, nvm/buffers.py), updated
from the interior next to the edge, and the volumes that went in and out.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq


@dataclass
class OpenEdge:
    """One open edge of the domain as the case gives it (edge k joins vertex k and k + 1)."""

    index: int
    kind: str                              # inflow | outflow
    discharge: float | None = None         # inflow: q per unit width of the edge (m^2/s)
    hydrograph: np.ndarray | None = None   # inflow: (K, 2) table of (t, q), linear in between
    depth: float | None = None             # inflow: imposed when supercritical; outflow: imposed depth
    # outflow with depth None is `free` (transmissive): the interior state leaves unchanged
    label: int | None = None               # the edge's number as the case file gives it (for messages)

    @property
    def name(self) -> str:
        return f"edge {self.label if self.label is not None else self.index}"

    def discharge_at(self, t: float) -> float:
        if self.hydrograph is not None:
            return float(np.interp(t, self.hydrograph[:, 0], self.hydrograph[:, 1]))
        return float(self.discharge)

    def inflow_volume(self, t0: float, t1: float) -> float:
        """Integral of q over [t0, t1] (exact for the piecewise-linear hydrograph)."""
        if self.hydrograph is None:
            return float(self.discharge) * (t1 - t0)
        table = self.hydrograph
        inner = table[(table[:, 0] > t0) & (table[:, 0] < t1), 0]
        times = np.concatenate([[t0], inner, [t1]])
        return float(np.trapezoid(np.interp(times, table[:, 0], table[:, 1]), times))


def inflow_state(discharge: float, outgoing: float, g: float, imposed_depth: float | None = None):
    """(depth, normal velocity) at an inflow edge.

    `outgoing` is J- = u_n - 2c of the interior next to the edge. Where the imposed discharge
    is supercritical at the imposed depth (or no J- can be matched: the interior is
    supercritical too), the depth is imposed; otherwise q / h - 2 sqrt(g h) = J- gives h.
    """
    q = float(discharge)
    if q <= 0:   # nothing comes in: still water whose depth the interior's J- = -2c sets
        return (max(-outgoing, 0.0) / 2.0) ** 2 / g, 0.0
    critical = (q * q / g) ** (1.0 / 3.0)
    if imposed_depth is not None and q / imposed_depth > math.sqrt(g * imposed_depth):
        return imposed_depth, q / imposed_depth                      # supercritical: both imposed

    def residual(h):
        return q / h - 2.0 * math.sqrt(g * h) - outgoing

    # subcritical branch: h above critical; residual decreases with h
    if residual(critical) <= 0:   # the interior asks for a supercritical state: impose what we have
        h = imposed_depth if imposed_depth is not None else critical
        return h, q / h
    hi = critical * 2.0
    while residual(hi) > 0:
        hi *= 2.0
    h = brentq(residual, critical, hi, xtol=1e-14 * hi, rtol=1e-14)
    return h, q / h


def outflow_state(interior_depth: float, interior_normal_velocity: float, g: float,
                  imposed_depth: float | None):
    """(depth, normal velocity) at an outflow edge; the normal points into the domain, so u_n < 0 leaves.

    A free edge, or a supercritical interior (u_n < -c), passes the interior state on;
    otherwise J- = u_n - 2c of the interior and the imposed depth give u_n = J- + 2 sqrt(g h).
    """
    c = math.sqrt(g * max(interior_depth, 0.0))
    if imposed_depth is None or interior_normal_velocity < -c:
        return interior_depth, interior_normal_velocity
    outgoing = interior_normal_velocity - 2.0 * c
    return imposed_depth, outgoing + 2.0 * math.sqrt(g * imposed_depth)


# --------------------------------------------------------------------------- edges as the methods see them
class EdgeFrame:
    """An open edge as the particles see it: origin, unit tangent, inward unit normal, length."""

    def __init__(self, spec: OpenEdge, origin, tangent, normal, length: float, spacing: float):
        self.spec = spec
        self.origin = np.asarray(origin, dtype=float)
        self.tangent = np.asarray(tangent, dtype=float)
        self.normal = np.asarray(normal, dtype=float)
        self.length = float(length)
        lanes = max(1, int(round(length / spacing)))
        self.lane_width = length / lanes
        self.lanes = (np.arange(lanes) + 0.5) * self.lane_width   # offsets along the tangent
        self.depth = 0.0             # the boundary state, updated from the interior every evaluation
        self.normal_velocity = 0.0

    def coordinates(self, position):
        """(distance inside along the normal, offset along the tangent) of each point."""
        x = position[:, 0] - self.origin[0]   # by components: a (n, 2) @ (2,) product costs more on small n
        y = position[:, 1] - self.origin[1]
        return x * self.normal[0] + y * self.normal[1], x * self.tangent[0] + y * self.tangent[1]

    def facing(self, position):
        """Points whose projection falls on the edge (with a lane's tolerance at the ends)."""
        _, s = self.coordinates(position)
        return (s >= -0.5 * self.lane_width) & (s <= self.length + 0.5 * self.lane_width)


class OpenEdges:
    """The open edges of a domain as a method sees them: one frame per edge, its boundary state
    (updated from the interior next to it) and the water that entered and left through them."""

    def __init__(self, domain, spacing: float, g: float):
        self.spacing = float(spacing)
        self.g = float(g)
        self.frames: list[EdgeFrame] = []
        for spec in domain.open_edges:
            if domain.dim == 1:
                x = domain.vertices[spec.index, 0]
                normal = np.array([1.0, 0.0]) if spec.index == 0 else np.array([-1.0, 0.0])
                frame = EdgeFrame(spec, [x, 0.0], [0.0, 1.0], normal, 1.0, spacing)
                frame.lanes = np.zeros(1)
                frame.lane_width = 1.0   # per unit width in 1D
            else:
                p0, p1, normal = domain.edges()[spec.index]
                length = float(np.linalg.norm(p1 - p0))
                frame = EdgeFrame(spec, p0, (p1 - p0) / length, normal, length, spacing)
            self.frames.append(frame)
        self.dim = domain.dim
        # the method's depth of a uniform particle lattice over its nominal depth (SPH sums a lattice
        # slightly high): buffer depths are scaled by it, so a uniform state stays an equilibrium
        self.depth_scale = 1.0
        self.volume_in = 0.0
        self.volume_out = 0.0
        self.particles_in = 0
        self.particles_out = 0

    # ------------------------------------------------------------------ boundary states
    def update_states(self, state, time: float) -> None:
        """Depth and normal velocity of every buffer from the particles just inside its edge."""
        fluid = state.fluid
        for frame in self.frames:
            inside, _ = frame.coordinates(state.position)
            near = fluid & (inside >= 0) & (inside < 3.0 * self.spacing) & frame.facing(state.position)
            if np.any(near):
                h = float(np.mean(state.depth[near])) / self.depth_scale
                un = float(np.mean(state.velocity[near] @ frame.normal))
            else:   # nothing there yet (dry start): the imposed values alone
                h = frame.spec.depth if frame.spec.depth is not None else max(frame.depth, 1e-3)
                un = frame.normal_velocity
            if frame.spec.kind == "inflow":
                q = frame.spec.discharge_at(time)
                frame.depth, frame.normal_velocity = inflow_state(q, un - 2.0 * math.sqrt(self.g * h), self.g,
                                                                  frame.spec.depth)
            else:
                frame.depth, frame.normal_velocity = outflow_state(h, un, self.g, frame.spec.depth)

    def report(self) -> dict:
        return {"volume_in": self.volume_in, "volume_out": self.volume_out,
                "particles_in": self.particles_in, "particles_out": self.particles_out}

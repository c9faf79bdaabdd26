"""SPH's open edges: layers of buffer particles beyond each inflow and outflow edge."""
from __future__ import annotations

import numpy as np

from ..boundaries import EdgeFrame, OpenEdges
from ..state import BUFFER_IN, BUFFER_OUT


class ParticleBuffers(OpenEdges):
    """Layers of particles beyond each open edge: the inflow and outflow of a particle method.

    Buffer particles lie outside the domain, carry the edge's boundary state (depth and normal
    velocity from `inflow_state` / `outflow_state` with the interior next to the edge) and
    move with it; they give the particles inside a full kernel support. An inflow buffer
    particle that crosses its edge joins the flow and a new one is made at the back of its
    lane, carrying depth x spacing x lane width of water, so the imposed discharge enters; a
    particle that leaves through an outflow edge joins that buffer and is dropped once past
    it. The volumes that entered and left are summed exactly as they cross.
    """

    def __init__(self, domain, spacing: float, layers: int, g: float):
        super().__init__(domain, spacing, g)
        self.layers = int(layers)
        self.next_id = 0
        self.volume_scale = 1.0   # water of a new particle over its cell's depth x area (fitted masses)

    # ------------------------------------------------------------------ set-up
    def seed(self, state, bed, time: float = 0.0) -> None:
        """Fill every buffer with `layers` rows of particles in the boundary state at t = 0."""
        self.next_id = int(state.particle_id.max()) + 1 if state.n else 0
        self.update_states(state, time)
        for frame in self.frames:
            rows = (np.arange(self.layers) + 0.5) * self.spacing
            s, d = np.meshgrid(frame.lanes, -rows)
            pos = frame.origin + s.reshape(-1, 1) * frame.tangent + d.reshape(-1, 1) * frame.normal
            code = BUFFER_IN if frame.spec.kind == "inflow" else BUFFER_OUT
            self._add(state, frame, pos, bed, code)

    def _add(self, state, frame: EdgeFrame, pos, bed, code) -> None:
        n = len(pos)
        depth = np.full(n, frame.depth)
        velocity = np.tile(frame.normal_velocity * frame.normal, (n, 1))
        volume = depth * self.spacing * frame.lane_width * self.volume_scale
        ids = self.next_id + np.arange(n)
        self.next_id += n
        state.append(pos, velocity, volume, depth, bed(pos), ids, np.full(n, code))

    def members(self, state):
        """For each frame, the indices of its buffer particles."""
        buffered = np.nonzero(state.boundary >= BUFFER_IN)[0]
        if len(self.frames) == 1:
            return [buffered]
        gaps = np.array([_outside_distance(frame, state.position[buffered]) for frame in self.frames])
        owner = np.argmin(gaps, axis=0)
        return [buffered[owner == k] for k in range(len(self.frames))]

    def impose_velocity(self, state, velocity) -> None:
        for frame, idx in zip(self.frames, self.members(state)):
            velocity[idx] = frame.normal_velocity * frame.normal

    def prescribed_depth(self, state):
        """(indices, depths) of the buffer particles."""
        parts = [(idx, np.full(len(idx), frame.depth * self.depth_scale))
                 for frame, idx in zip(self.frames, self.members(state))]
        if not parts:
            return np.empty(0, dtype=np.int64), np.empty(0)
        return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])

    # ------------------------------------------------------------------ particles in and out
    def exchange(self, state, bed, time: float):
        """Move particles between the domain and the buffers after a step.

        Returns how many particles were appended at the end (new inflow rows; the method sets
        its own arrays for them), None when nothing changed.
        """
        keep = np.ones(state.n, dtype=bool)
        boundary = state.boundary.copy()
        members = self.members(state)
        new_rows = []
        for frame, idx in zip(self.frames, members):
            inside, _ = frame.coordinates(state.position[idx])
            if frame.spec.kind == "inflow":
                crossed = idx[inside >= 0]
                boundary[crossed] = 0
                self.volume_in += float(np.sum(state.volume[crossed]))
                self.particles_in += len(crossed)
                if len(crossed):   # the lane's next particle, one buffer length behind
                    new_rows.append((frame, state.position[crossed] - self.layers * self.spacing * frame.normal))
            else:
                back = idx[inside >= 0]                         # flow reversed into the domain
                boundary[back] = 0
                self.volume_in += float(np.sum(state.volume[back]))
                keep[idx[inside < -self.layers * self.spacing]] = False   # past the buffer: gone
        fluid = np.nonzero(state.boundary < BUFFER_IN)[0]
        for frame in self.frames:
            inside, _ = frame.coordinates(state.position[fluid])
            left = fluid[(inside < 0) & frame.facing(state.position[fluid])]
            left = left[boundary[left] < BUFFER_IN]
            if len(left) == 0:
                continue
            self.volume_out += float(np.sum(state.volume[left]))
            self.particles_out += len(left)
            if frame.spec.kind == "outflow":
                boundary[left] = BUFFER_OUT
            else:
                keep[left] = False                              # backwards through an inflow edge
        changed = np.any(boundary != state.boundary) or not np.all(keep) or new_rows
        if not changed:
            return None
        state.boundary[:] = boundary
        n_before = int(keep.sum())
        state.take(keep)
        for frame, pos in new_rows:
            self._add(state, frame, pos, bed, BUFFER_IN)
        return state.n - n_before


def _outside_distance(frame: EdgeFrame, position) -> np.ndarray:
    """Distance from each point to the edge segment (for assigning buffer particles to edges)."""
    inside, s = frame.coordinates(position)
    along = np.clip(s, 0.0, frame.length) - s
    return np.hypot(inside, along)

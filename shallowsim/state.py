"""The particle arrays: the state the time loop advances and the method reads and writes.

One container carries every per-particle array, the method's own included (smoothing lengths,
wall flags...: `declare`d by the method), so that removing, adding and reordering particles
(`take`, `append`) keep them all in step. Methods update arrays in place; they never rebind them.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

FLUID, ON_WALL, BUFFER_IN, BUFFER_OUT = 0, 1, 2, 3   # `boundary` codes (buffers: beyond inflow / outflow edges)


@dataclass
class ParticleState:
    """Particles of water. Positions and velocities are (N, 2); in 1D the y components stay 0."""

    dim: int
    position: np.ndarray
    velocity: np.ndarray
    volume: np.ndarray        # water volume carried by each particle (m^2 in 1D, m^3 in 2D)
    depth: np.ndarray
    bed: np.ndarray
    particle_id: np.ndarray
    g: float = 9.81
    time: float = 0.0
    step: int = 0
    boundary: np.ndarray | None = None   # FLUID, ON_WALL, BUFFER_IN or BUFFER_OUT
    arrays: dict = field(default_factory=dict)   # the method's per-particle arrays, by name
    fills: dict = field(default_factory=dict)    # ... and the value a new particle gets in each

    CORE = ("position", "velocity", "volume", "depth", "bed", "particle_id", "boundary")

    def __post_init__(self):
        if self.boundary is None:
            self.boundary = np.zeros(len(self.volume), dtype=np.int8)

    @property
    def n(self) -> int:
        return len(self.volume)

    @property
    def free_surface(self) -> np.ndarray:
        return self.depth + self.bed

    @property
    def speed(self) -> np.ndarray:
        return np.linalg.norm(self.velocity, axis=1)

    @property
    def froude(self) -> np.ndarray:
        return self.speed / np.sqrt(self.g * np.maximum(self.depth, 1e-300))

    @property
    def fluid(self) -> np.ndarray:
        """Particles inside the domain (not in the buffers beyond open edges)."""
        return self.boundary < BUFFER_IN

    @property
    def total_volume(self) -> float:
        """The water in the domain (buffer particles beyond open edges excluded)."""
        return float(np.sum(self.volume[self.fluid]))

    def declare(self, name: str, values, fill=0) -> np.ndarray:
        """Add (or reset) a per-particle array of the method; `fill` is what appended particles get."""
        values = np.ascontiguousarray(values)
        if len(values) != self.n:
            raise ValueError(f"particle array {name!r} has {len(values)} entries for {self.n} particles")
        self.arrays[name] = values
        self.fills[name] = fill
        return values

    def _all(self):
        for name in self.CORE:
            yield name, getattr(self, name), lambda value, name=name: setattr(self, name, value)
        for name in list(self.arrays):
            yield name, self.arrays[name], lambda value, name=name: self.arrays.__setitem__(name, value)

    def take(self, keep: np.ndarray) -> None:
        """Keep only the particles where `keep` (a mask or an index array, which may reorder) says so."""
        for _, values, put in self._all():
            put(np.ascontiguousarray(values[keep]))

    def append(self, position, velocity, volume, depth, bed, particle_id, boundary, **arrays) -> None:
        """Add particles at the end (ids chosen by the caller, unique over the run); the method's
        arrays not given take their declared fill."""
        unknown = set(arrays) - set(self.arrays)
        if unknown:
            raise ValueError(f"no such particle array: {', '.join(sorted(unknown))}")
        n_new = len(volume)
        given = dict(position=position, velocity=velocity, volume=volume, depth=depth, bed=bed,
                     particle_id=particle_id, boundary=boundary, **arrays)
        for name, old, put in self._all():
            extra = given.get(name)
            if extra is None:
                extra = np.full((n_new,) + old.shape[1:], self.fills[name], dtype=old.dtype)
            extra = np.asarray(extra, dtype=old.dtype)
            if extra.ndim == 0 or (extra.ndim < old.ndim):
                extra = np.broadcast_to(extra, (n_new,) + old.shape[1:])
            put(np.ascontiguousarray(np.concatenate([old, extra])))

    def point_fields(self) -> dict[str, np.ndarray]:
        """The per-particle fields written to every output (names fixed by the output format)."""
        velocity3 = np.zeros((self.n, 3))
        velocity3[:, :2] = self.velocity
        return {
            "depth": self.depth,
            "free_surface": self.free_surface,
            "bed": self.bed,
            "velocity": velocity3,
            "speed": self.speed,
            "froude": self.froude,
            "volume": self.volume,
            "particle_id": self.particle_id,
            "boundary": self.boundary,
        }

"""The particle arrays shared by every method and the time loop."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

BUFFER_IN, BUFFER_OUT = 2, 3   # `boundary` codes of the particles beyond inflow / outflow edges


@dataclass
class ParticleState:
    """Particles of water. Positions and velocities are (N, 2); in 1D the y components stay 0."""

    dim: int
    position: np.ndarray
    velocity: np.ndarray
    volume: np.ndarray        # water volume carried by each particle (m^2 in 1D, m^3 in 2D); fixed in time
    depth: np.ndarray
    bed: np.ndarray
    particle_id: np.ndarray
    g: float = 9.81
    time: float = 0.0
    step: int = 0
    boundary: np.ndarray | None = None   # 1 kept on a wall, 2 / 3 in an inflow / outflow buffer, else 0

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
        if self.boundary is None:
            return np.ones(self.n, dtype=bool)
        return self.boundary < BUFFER_IN

    @property
    def total_volume(self) -> float:
        """The water in the domain (buffer particles beyond open edges excluded)."""
        if self.boundary is None:
            return float(np.sum(self.volume))
        return float(np.sum(self.volume[self.fluid]))

    def take(self, keep: np.ndarray) -> None:
        """Keep only the particles where `keep` (a mask or index array) says so."""
        for name in ("position", "velocity", "volume", "depth", "bed", "particle_id"):
            setattr(self, name, np.ascontiguousarray(getattr(self, name)[keep]))
        if self.boundary is not None:
            self.boundary = np.ascontiguousarray(self.boundary[keep])

    def append(self, position, velocity, volume, depth, bed, particle_id, boundary) -> None:
        """Add particles at the end (ids chosen by the caller, unique over the run)."""
        if self.boundary is None:
            self.boundary = np.zeros(self.n, dtype=np.int8)
        for name, extra in (("position", position), ("velocity", velocity), ("volume", volume), ("depth", depth),
                            ("bed", bed), ("particle_id", particle_id), ("boundary", boundary)):
            old = getattr(self, name)
            setattr(self, name, np.ascontiguousarray(np.concatenate([old, np.asarray(extra, dtype=old.dtype)])))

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
            "boundary": self.boundary if self.boundary is not None else np.zeros(self.n, dtype=np.int8),
        }

"""The particle arrays shared by every method and the time loop."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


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
    boundary: np.ndarray | None = None   # 1 for particles a method keeps on a wall, else 0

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
    def total_volume(self) -> float:
        return float(np.sum(self.volume))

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

"""Numerical parameters of the SPH method, with the defaults that measured best (see README)."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass
class SPHParameters:
    kernel: str = "wendland_c2"        # gaussian | gaussian_truncated | cubic_spline | wendland_c2
    smoothing: float = 1.6             # l = smoothing x spacing (x (volume/depth)^(1/dim) when variable)
    kappa: float = 2.0                 # Gaussian cut-off radius in units of l
    smoothing_length: str = "variable"  # variable | fixed
    correction: str = "none"           # none | partial | full (Shepard correction of grad W)
    viscosity: str = "monaghan"        # monaghan | riemann
    alpha: float = 1.0                 # viscosity coefficient (Riemann: scales the source's (5.40))
    beta: float = 0.0                  # Monaghan's quadratic coefficient
    eps: float = 0.01                  # regularisation of 1/r, relative to l
    momentum: str = "auto"             # auto | conservative | balanced | source
    initial_mass: str = "area"         # area | fit
    moment_correction: bool = True     # difference terms (bed, or eta when balanced) exact for linear fields


#: the source's own scheme (chapter 5): `sph: {preset: source}`
SOURCE_PRESET = dict(kernel="gaussian_truncated", smoothing=2.0, kappa=2.0, smoothing_length="fixed",
                     correction="partial", viscosity="riemann", momentum="source")

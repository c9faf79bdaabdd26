"""Numerical parameters of the Natural Volume Method, with the defaults that measured best (README)."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass
class NVMParameters:
    momentum: str = "compatible"       # compatible (mass-cell pressure, variational) | conservative (Voronoi
    #                                    flux g h^2/2, balanced over the bed) | source ((7.9) as printed)
    alpha: float = 1.5                 # Rusanov dissipation of Pi_IJ where nodes approach (the source: 0.5-2)
    alpha_expansion: float = 1.0       # ... where they recede (the source: = alpha)
    viscosity: str = "muscl"           # muscl (receding jumps of limited reconstructions) | rusanov (node jumps)
    eps: float = 0.01                  # regularisation of 1/|x_I - x_J|, relative to the spacing
    interpolation: str = "laplace"     # laplace | sibson: natural-neighbour weights
    flux: str = "laplace"              # laplace (eta interpolated at the edge midpoint, (7.9)) | mean
    boundary: str = "slide"            # wall nodes slide along their wall; corner nodes stay
    adapt: bool = False                # merge / split nodes by the distance ratio (6.19)
    merge_ratio: float = 0.1           # ... merge a node whose ratio R falls below this
    split_ratio: float = 1.9           # ... insert a node beside one whose ratio R exceeds this
    remap: bool = True                 # remap the mass cells when one inverts or degenerates
    cfl_limit: float = 0.5             # largest time.cfl accepted (raising it prints a warning)
    jitter: float = 0.0                # random displacement of the interior lattice, x spacing


#: the source's own scheme (chapters 6-7): `nvm: {preset: source}`
SOURCE_PRESET = dict(momentum="source", alpha=0.5, alpha_expansion=0.5, viscosity="rusanov")

"""Numerical parameters of the Natural Volume Method, with the defaults that measured best (README).

Each field declares the values it accepts; `validation.parse_options` checks a case's `nvm:`
section against these declarations.
"""
from __future__ import annotations

from dataclasses import dataclass

from ..validation import option_choice, option_flag, option_internal, option_number


@dataclass
class NVMParameters:
    momentum: str = option_choice("compatible", ("compatible", "conservative", "source"),
                                  help="compatible (mass-cell pressure, variational) | source ((7.9) on the "
                                       "Voronoi cells; conservative is read as source)")
    alpha: float = option_number(1.5, minimum=0, help="Rusanov dissipation where nodes approach (source: 0.5-2)")
    alpha_expansion: float = option_number(1.0, minimum=0, help="... where they recede (the source: = alpha)")
    viscosity: str = option_choice("muscl", ("rusanov", "muscl"),
                                   help="muscl (receding jumps of limited reconstructions) | rusanov (node jumps)")
    viscosity_switch: float = option_number(0.05, minimum=0, maximum=1.0,
                                            help="muscl: where nodes approach, the limited jump too unless the "
                                                 "pair's relative depth jump reaches this (a shock), blended by "
                                                 "min(1, jump / this); 0: the full jump there (off)")
    relax: float = option_number(0.0, minimum=0, maximum=2.0,
                                 help="compatible: mass-cell vertices drift with the pressure of the cells' "
                                      "limited reconstructions at them, relax f~_v / (c h spacing), damping "
                                      "the odd-even depth mode (0: off, the default; off at wet and open edges)")
    eps: float = option_number(0.01, exclusive_minimum=0, maximum=1.0,
                               help="regularisation of 1/|x_I - x_J|, relative to the spacing")
    interpolation: str = option_choice("laplace", ("laplace", "sibson"), help="natural-neighbour weights")
    flux: str = option_choice("laplace", ("laplace", "mean"),
                              help="eta at the edge midpoints (source form): interpolated (7.9) | the mean")
    boundary: str = option_choice("slide", ("slide",), help="wall nodes slide along their wall; corners stay")
    adapt: bool = option_flag(False, help="merge / split nodes by the distance ratio (6.19)")
    merge_ratio: float = option_number(0.1, exclusive_minimum=0, maximum=0.9,
                                       help="merge a node whose ratio R falls below this")
    split_ratio: float = option_number(1.9, minimum=1.1, help="insert a node beside one whose R exceeds this")
    remap: bool = option_flag(True, help="remap the mass cells when one inverts or degenerates")
    cfl_limit: float = option_number(0.5, exclusive_minimum=0, maximum=2.0,
                                     help="largest time.cfl accepted (raising it prints a warning)")
    jitter: float = option_number(0.0, minimum=0, maximum=0.3,
                                  help="random displacement of the interior lattice, x spacing")
    columns: bool = option_internal(False, help="a 1D case solved as a channel: its cross-sections move as one")


#: the source's own scheme (chapters 6-7): `nvm: {preset: source}`
SOURCE_PRESET = dict(momentum="source", alpha=0.5, alpha_expansion=0.5, viscosity="rusanov")
PRESETS = {"source": SOURCE_PRESET}

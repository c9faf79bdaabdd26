"""Numerical parameters of the SPH method, with the defaults that measured best (see README).

Each field declares the values it accepts; `validation.parse_options` checks a case's `sph:`
section against these declarations.
"""
from __future__ import annotations

from dataclasses import dataclass

from ..validation import option_choice, option_flag, option_number

KERNEL_NAMES = ("gaussian", "gaussian_truncated", "cubic_spline", "wendland_c2", "wendland_c4")

# variable l may grow by this factor within one evaluation before the neighbour list is rebuilt: the
# list holds every pair within LIST_GROWTH x support, so its size and the pair loops' work grow as its
# square (1.2 -> 1.1: the channel at 30k 11 % faster, 0-2 more rebuilds a run, same answers)
LIST_GROWTH = 1.1


@dataclass
class SPHParameters:
    kernel: str = option_choice("wendland_c4", KERNEL_NAMES)
    smoothing: float = option_number(1.8, minimum=0.5, maximum=6.0,
                                     help="l = smoothing x spacing (x (volume/depth)^(1/dim) when variable)")
    kappa: float = option_number(2.0, minimum=1.0, maximum=5.0, help="Gaussian cut-off radius in units of l")
    smoothing_length: str = option_choice("variable", ("variable", "fixed"))
    correction: str = option_choice("none", ("none", "partial", "full"), help="Shepard correction of grad W")
    viscosity: str = option_choice("monaghan", ("monaghan", "riemann"))
    alpha: float = option_number(1.0, minimum=0, help="viscosity coefficient (Riemann: scales the source's (5.40))")
    beta: float = option_number(0.0, minimum=0, help="quadratic coefficient on approaching pairs (both "
                                                             "viscosities; Monaghan's beta)")
    viscosity_switch: float = option_number(0.0, minimum=0, maximum=1.0,
                                            help="> 0: a pair's viscosity x min(1, its relative depth jump / "
                                                 "this); 0: always full")
    reconstruction: str = option_choice("none", ("none", "muscl", "muscl_bj"),
                                        help="viscosity on the velocity jump the (minmod; muscl_bj: also "
                                             "Barth-Jespersen limited) gradients leave")
    eps: float = option_number(0.01, exclusive_minimum=0, maximum=1.0, help="regularisation of 1/r, relative to l")
    momentum: str = option_choice("auto", ("auto", "conservative", "balanced", "source"))
    initial_mass: str = option_choice("fit", ("fit", "area"),
                                      help="fit: masses solve sum_j m_j W_ij = h0_i (no lattice bias); "
                                           "area: cell depth x cell area")
    seeding: str = option_choice("graded", ("graded", "lattice"),
                                 help="graded: cells refined on the deep side of free-surface jumps so "
                                      "equal masses meet")
    grading_length: float = option_number(0.05, exclusive_minimum=0, maximum=1.0,
                                          help="graded: width of the refined zone, in units of the "
                                               "domain's extent")
    moment_correction: bool = option_flag(True, help="difference terms (bed, or eta when balanced) exact for "
                                                     "linear fields")


#: the source's own scheme (chapter 5): `sph: {preset: source}`
SOURCE_PRESET = dict(kernel="gaussian_truncated", smoothing=2.0, kappa=2.0, smoothing_length="fixed",
                     correction="partial", viscosity="riemann", momentum="source", initial_mass="area",
                     seeding="lattice", reconstruction="none")
PRESETS = {"source": SOURCE_PRESET}

"""shallowsim: a Lagrangian shallow-water simulator (SPH and the Natural Volume Method)."""

__version__ = "0.1.0"

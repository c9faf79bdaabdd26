"""The method interface and the registry of methods by name.

A numerical method is two objects, as in PySPH (its `Scheme` and the solver it builds):

* a `MethodSpec`, light to import, that belongs to the input layer: the method's name, its
  parameters (a dataclass whose options are declared next to their fields, see
  validation.py) and presets, how it adjusts and checks a case before anything is seeded
  (raising `CaseError`), and how it builds its solver;
* a `Method`, the solver: it seeds the particles, computes accelerations and the stable
  time step, keeps particles inside the domain, and answers the analysis and the outputs.
  The time loop, the outputs and the analysis call only the hooks declared below.

A method is a subpackage of `shallowsim` whose `__init__` defines `METHOD`, a MethodSpec;
`method_names()` finds them. Code outside the package (a test, a plug-in) adds one with
`register`. Nothing else in the package names a method.
"""
from __future__ import annotations

import abc
import dataclasses
import importlib
import math
import pkgutil

import numpy as np
from scipy.spatial import cKDTree

from .errors import CaseError
from .geometry import Domain
from .lattice import seed_state
from .state import ParticleState
from .validation import parse_options, suggestion


class Method(abc.ABC):
    """The solver object of a method: what the time loop, the outputs and the analysis use.

    Required: `initialise`, `accelerations`, `stable_dt`, `sample_depth`. The others have
    defaults that fit a method without walls to enforce, open edges, adaptivity or cells.
    A method keeps its per-particle arrays in `state.arrays` (`ParticleState.declare`), so
    that particles added or removed anywhere keep them in step.
    """

    name: str = ""
    writes_cells: bool = False   # True: `cell_output` gives a polygon series (`<case>_cells.pvd`)

    def seed(self, case) -> ParticleState:
        """The particles at t = 0 (default: the case's lattice, volume = depth x cell area)."""
        return seed_state(case)

    @abc.abstractmethod
    def initialise(self, state: ParticleState) -> None:
        """Prepare the method for `state` (depths, neighbour structures, the method's arrays)."""

    @abc.abstractmethod
    def accelerations(self, state: ParticleState, velocity: np.ndarray) -> np.ndarray:
        """(N, 2) accelerations at the current positions; `velocity` is the one the viscosity sees.

        Updates state.depth (and state.bed) in place for the current positions.
        """

    @abc.abstractmethod
    def stable_dt(self, state: ParticleState, cfl: float) -> float:
        """The largest stable time step for the Courant number `cfl`."""

    @abc.abstractmethod
    def sample_depth(self, state: ParticleState, points: np.ndarray) -> np.ndarray:
        """The depth at arbitrary (M, 2) points by the method's own interpolant (0 on dry land)."""

    def sample_velocity(self, state: ParticleState, points: np.ndarray) -> np.ndarray:
        """The (M, 2) velocity at arbitrary points (default: the nearest particle's)."""
        return state.velocity[cKDTree(state.position).query(np.asarray(points, dtype=float))[1]]

    def time_step_cause(self, state: ParticleState) -> str:
        """What limits the stable time step now, in one line (the fastest signal by default)."""
        fluid = np.nonzero(state.fluid)[0]
        if len(fluid) == 0:
            return "no particle in the domain"
        signal = np.sqrt(state.g * np.maximum(state.depth[fluid], 0.0)) + np.linalg.norm(state.velocity[fluid], axis=1)
        i = int(fluid[np.argmax(signal)])
        return f"fastest signal: {describe_particle(state, i)}"

    def constrain(self, state: ParticleState, velocity: np.ndarray) -> int:
        """After a position update: put particles back inside the domain (walls), in place;
        returns how many were moved."""
        return 0

    def adapt(self, state: ParticleState) -> bool:
        """Between steps: add, remove or exchange particles (open edges, refinement); True when the
        particles changed, so the time loop evaluates the accelerations again."""
        return False

    def check(self, state: ParticleState) -> str | None:
        """A method-specific problem with the state (tangled cells...), one line, or None."""
        return None

    def open_flow(self) -> dict | None:
        """Water through the open edges so far: {volume_in, volume_out, ...}, None without them."""
        return None

    def diagnostics(self) -> dict:
        """Counters for summary.json (rebuilds, remaps, ...)."""
        return {}

    def settings(self) -> dict:
        """The parameters the run used, as summary.json records them."""
        params = getattr(self, "params", None)
        return dataclasses.asdict(params) if dataclasses.is_dataclass(params) else {}

    def describe(self) -> str:
        """The method's settings in one line, for `shallowsim check`."""
        return ", ".join(f"{k} {v}" for k, v in self.settings().items())

    def cell_output(self, state: ParticleState):
        """(points, polygon sizes, cell data) of the method's cells, when `writes_cells`."""
        return None


def describe_particle(state: ParticleState, i: int) -> str:
    """`particle 12 at (x, y), depth h m, speed u m/s`: where a message points to."""
    x, y = state.position[i]
    return (f"particle {int(state.particle_id[i])} at ({x:.6g}, {y:.6g}), depth {state.depth[i]:.3g} m, "
            f"speed {float(np.linalg.norm(state.velocity[i])):.3g} m/s")


class MethodSpec:
    """The declaration of a method, used by the input layer (case.py) and to build the solver."""

    name: str = ""
    description: str = ""
    parameters: type = type(None)   # a dataclass whose fields are declared options (validation.py)
    presets: dict = {}              # preset name -> field values (`<name>: {preset: NAME}`)

    def parse(self, section, path: str):
        """The method's parameters from its case section, checked key by key, then together."""
        params = parse_options(self.parameters, section, path, self.presets)
        self.check_parameters(params, path)
        return params

    def check_parameters(self, params, path: str) -> None:
        """Checks that need several parameters at once (raise CaseError naming the key)."""

    def default_layout(self, domain: Domain) -> str:
        """The particle lattice when the case does not choose one."""
        return "square"

    def adjust_case(self, case) -> None:
        """Adapt a validated case to the method before the checks (e.g. solve a line as a channel)."""

    def check_case(self, case) -> None:
        """The method's cross-checks of a whole case (raise CaseError naming the key); they run
        before anything is seeded. May append to case.warnings."""

    def particle_count(self, case) -> float:
        """About how many particles (nodes) the run will hold, before seeding: the lattice over the
        whole domain (dry parts included, so an upper bound)."""
        spacing, domain = case.particles.spacing, case.domain
        cell = spacing ** domain.dim * (math.sqrt(3) / 2 if domain.dim == 2 and case.particles.layout == "hex" else 1)
        return domain.area / cell

    def bytes_per_particle(self, case) -> float:
        """Peak memory of a run per particle (node): state, neighbour structures, the time integrator's
        copies and the output buffers. The default is a cautious guess; a method measures its own
        (benchmarks/bench_memory.py)."""
        return 4000.0

    def bytes_per_output(self, case) -> float:
        """Disk bytes per particle of one output time: the VTU and the HDF5 file of the point data
        (nine fields, geometry, topology: about 120 bytes each uncompressed)."""
        return 240.0

    def build(self, case) -> Method:
        """The solver for a validated case."""
        raise NotImplementedError


_REGISTRY: dict[str, MethodSpec] = {}
_discovered = False


def register(spec: MethodSpec, replace: bool = False) -> MethodSpec:
    """Make a method available by its name (case files, --method, sweeps)."""
    if not spec.name or not spec.name.isidentifier():
        raise ValueError(f"a method needs an identifier as its name, got {spec.name!r}")
    if spec.name in _REGISTRY and not replace and _REGISTRY[spec.name] is not spec:
        raise ValueError(f"a method named {spec.name!r} is already registered")
    _REGISTRY[spec.name] = spec
    return spec


def unregister(name: str) -> None:
    _REGISTRY.pop(name, None)


def _discover() -> None:
    """Register the methods that ship as subpackages of shallowsim (each defines METHOD)."""
    global _discovered
    if _discovered:
        return
    _discovered = True
    package = importlib.import_module(__package__)
    for info in pkgutil.iter_modules(package.__path__):
        if info.ispkg:
            module = importlib.import_module(f"{__package__}.{info.name}")
            spec = getattr(module, "METHOD", None)
            if isinstance(spec, MethodSpec) and spec.name not in _REGISTRY:
                register(spec)


def method_names() -> tuple[str, ...]:
    _discover()
    return tuple(sorted(_REGISTRY))


def method_spec(name: str, key: str = "method") -> MethodSpec:
    """The registered method of that name; a CaseError naming `key` otherwise."""
    _discover()
    if name not in _REGISTRY:
        close = suggestion(name, _REGISTRY)
        hint = f"; did you mean '{close}'?" if close else ""
        raise CaseError(f"{key}: must be one of {', '.join(method_names())}, got '{name}'{hint}")
    return _REGISTRY[name]

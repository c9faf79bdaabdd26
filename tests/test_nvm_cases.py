"""The NVM solver on the bundled cases and on flows built to exercise remaps and adaptivity.

Thresholds sit above the measured figures (quoted beside them) and well below what a broken
scheme gives: a pressure force that is not exactly balanced over the bed moves a lake at rest
by 1e-4 .. 1e-2 m/s within 200 s, a mass cell that leaks changes the volume at 1e-6 or more.
"""
import textwrap

import meshio
import numpy as np
import pytest
from click.testing import CliRunner
from conftest import run_case, run_in_memory

from shallowsim import simulation
from shallowsim.analysis import reference_errors
from shallowsim.case import load_case
from shallowsim.cli import main
from shallowsim.integrate import run_loop


def _run_yaml(tmp_path, text, setup=None):
    """Load a case from YAML text, optionally change the prepared state, run it in memory."""
    path = tmp_path / "case.yaml"
    path.write_text(textwrap.dedent(text))
    case = load_case(path, [])
    prepared = simulation.prepare(case)
    if setup is not None:
        setup(prepared)
    initial_volume = prepared.state.total_volume
    result = run_loop(prepared.state, prepared.method, case.time, g=case.g, manning=case.manning,
                      on_output=lambda s: None)
    return case, prepared, result, initial_volume


def _inside(case, state, tol=1e-9):
    """Every node inside the domain or on its boundary, and the wall nodes on their wall."""
    on_edge = case.domain.edge_distance(state.position) <= tol
    return bool(np.all(case.domain.contains(state.position) | on_edge) and np.all(on_edge[state.boundary == 1]))


def _volume_checks(prepared, initial_volume, momentum_tolerance=1e-3):
    state, method = prepared.state, prepared.method
    assert abs(state.total_volume - initial_volume) <= 1e-12 * initial_volume
    # the depth on the Voronoi (momentum) cells carries the same water as the mass cells
    assert abs(method.momentum_cell_volume(state) - state.total_volume) <= momentum_tolerance * initial_volume
    assert np.all(np.isfinite(state.depth)) and np.all(state.depth > 0)


# --------------------------------------------------------------------------- lake at rest (C-property)
@pytest.mark.parametrize("end", [20.0, pytest.param(200.0, marks=pytest.mark.slow)])   # 200 s: the bundled run
def test_stagnation_lake_at_rest(end):
    case, prep, result = run_in_memory("stagnation", ["particles.spacing=5", f"time.end={end}"], method="nvm")
    assert result.status == "completed", result.message
    assert prep.state.time == pytest.approx(end)
    errors = reference_errors(case, prep.method, prep.state)
    assert errors["max_speed"] <= 1e-8                     # measured 3e-11
    assert errors["max_free_surface_deviation"] <= 1e-8    # measured 4e-11


BUMP_LAKE = """
    name: bump_lake
    method: nvm
    time: {end: 20.0, cfl: 0.4}
    domain:
      rectangle: {x: [0, 16], y: [0, 16]}
    particles: {spacing: 0.8, layout: LAYOUT}
    bed: {type: bump, center: [8, 8], height: 0.8, half_width: 5.0}
    initial: {free_surface: 1.0}
    nvm: {jitter: JITTER}
    reference: {type: lake_at_rest, level: 1.0}
"""


@pytest.mark.parametrize("layout, jitter", [("hex", 0.0), ("square", 0.0), ("hex", 0.25)])
def test_lake_at_rest_over_a_submerged_2d_bump(tmp_path, layout, jitter):
    """A round bump rising to 0.2 m under the surface: the water stays still on any node layout."""
    text = BUMP_LAKE.replace("LAYOUT", layout).replace("JITTER", str(jitter))
    case, prep, result, volume = _run_yaml(tmp_path, text)
    assert result.status == "completed", result.message
    assert prep.state.bed.max() > 0.75                     # the nodes do sit on the bump
    errors = reference_errors(case, prep.method, prep.state)
    assert errors["max_speed"] <= 1e-8                     # measured 1e-13 .. 1e-12
    assert errors["max_free_surface_deviation"] <= 1e-8
    _volume_checks(prep, volume, momentum_tolerance=1e-9)


# --------------------------------------------------------------------------- dam breaks
def test_channel_dam_break_against_stoker():
    case, prep, result, volume = run_case("dambreak_channel", ["time.output_interval=30"])
    assert result.status == "completed", result.message
    state = prep.state
    assert 9500 <= state.n <= 10500
    errors = reference_errors(case, prep.method, state)
    assert errors["E1_axis"] <= 0.05                       # measured 0.037
    assert errors["cross_channel_deviation"] <= 0.05       # measured 0.0034
    counts = prep.method.counts                            # the kinetic repair keeps the triangulation:
    assert counts["qhull_rebuilds"] <= max(1, 0.01 * counts["triangulations"])   # Qhull once, at the start
    assert _inside(case, state)
    _volume_checks(prep, volume)


@pytest.mark.parametrize("name, tolerance", [("channel_converging", 0.02),        # measured 0.0087
                                             ("channel_diverging", 0.02),         # measured 0.0085
                                             ("channel_contraction_slight", 0.08)])  # measured 0.065 (0.039 unlimited 1 / 0)
def test_channels_symmetric_and_conservative(name, tolerance):
    """Channels symmetric about y = 0: the depth at (x, y) and (x, -y) agree, volume is exact."""
    case, prep, result, volume = run_case(name, ["time.end=10", "time.output_interval=10"])
    assert result.status == "completed", result.message
    state = prep.state
    x = np.linspace(10.0, case.domain.bounds[1][0] - 10.0, 400)
    spread = []
    for y in (5.0, 12.0):
        upper = prep.method.sample_depth(state, np.column_stack([x, np.full_like(x, y)]))
        lower = prep.method.sample_depth(state, np.column_stack([x, np.full_like(x, -y)]))
        spread.append(np.max(np.abs(upper - lower)))
    amplitude = np.ptp(prep.method.sample_depth(state, np.column_stack([x, 0 * x])))
    assert max(spread) <= tolerance * amplitude   # the lattice itself is not exactly mirror-symmetric
    assert _inside(case, state)
    _volume_checks(prep, volume)


def test_sudden_contraction_completes_inside_the_domain():
    """The non-convex step from 80 m to 20 m: visibility-restricted neighbours, no node escapes."""
    case, prep, result, volume = run_case("channel_contraction_sudden")
    assert result.status == "completed", result.message
    state = prep.state
    assert _inside(case, state)
    # nothing sits in the two dry corners beyond the step
    x, y = state.position.T
    assert not np.any((x > 100 + 1e-9) & (np.abs(y) > 10 + 1e-9))
    _volume_checks(prep, volume)
    # the wave entered the narrow part
    assert prep.method.sample_depth(state, np.array([[110.0, 0.0]]))[0] > 0.955


def test_cylindrical_polar_layout_keeps_axisymmetry_better_than_square():
    """Depth on the 0 and 45 degree rays at t = 3 s, relative to the disturbance (the source's comparison)."""
    spread = {}
    for name in ("cylindrical", "cylindrical_square"):
        case, prep, result = run_in_memory(name, ["particles.count=4000", "time.end=3", "time.output_interval=3"])
        assert result.status == "completed", result.message
        r = np.linspace(0.0, 20.0, 800)
        ray0 = prep.method.sample_depth(prep.state, np.column_stack([r, 0 * r]))
        ray45 = prep.method.sample_depth(prep.state, np.column_stack([r, r]) / np.sqrt(2))
        spread[name] = np.trapezoid(np.abs(ray0 - ray45), r) / np.trapezoid(np.abs(ray0 - 0.95), r)
    assert spread["cylindrical"] <= 0.04                         # measured 0.026 (0.019 with 10 000 nodes)
    assert spread["cylindrical_square"] > 3 * spread["cylindrical"]   # measured 0.23 (0.11)


# --------------------------------------------------------------------------- remaps and adaptivity
BOX = """
    name: box
    method: nvm
    time: {end: END, cfl: 0.4, output_interval: END}
    domain:
      rectangle: {x: [0, 100], y: [0, 100]}
    particles: {count: 600}
    initial: {depth: 1.0}
    nvm: NVM
"""


def _swirl(prepared):
    """A rigid rotation about the centre: the walls shear the cells next to them until they tangle."""
    state = prepared.state
    r = state.position - 50.0
    state.velocity[:] = 0.06 * np.column_stack([-r[:, 1], r[:, 0]])
    prepared.method.constrain(state, state.velocity)


def _spread(prepared):
    """A radial expansion out of the centre: the nodes there draw apart, those at the walls pile up."""
    state = prepared.state
    state.velocity[:] = 0.1 * (state.position - 50.0)
    prepared.method.constrain(state, state.velocity)


def test_tangled_mass_cells_are_remapped_conservatively(tmp_path):
    text = BOX.replace("END", "20.0").replace("NVM", "{}")
    case, prep, result, volume = _run_yaml(tmp_path, text, _swirl)
    assert result.status == "completed", result.message
    assert prep.method.counts["remaps"] > 0
    _volume_checks(prep, volume, momentum_tolerance=5e-3)


def test_without_remap_a_tangled_run_stops_with_a_message(tmp_path):
    text = BOX.replace("END", "20.0").replace("NVM", "{remap: false}")
    case, prep, result, volume = _run_yaml(tmp_path, text, _swirl)
    assert result.status == "failed"
    assert "mass cell" in result.message and "remap" in result.message


def test_adaptivity_merges_and_splits_conserving_volume(tmp_path):
    # no dissipation where nodes recede: the expansion brings nodes at the walls close enough to merge
    text = BOX.replace("END", "4.0").replace("NVM", "{adapt: true, split_ratio: 1.3, viscosity: rusanov, alpha: 1, "
                                                    "alpha_expansion: 0}")
    case, prep, result, volume = _run_yaml(tmp_path, text, _spread)
    assert result.status == "completed", result.message
    counts = prep.method.counts
    assert counts["merges"] > 0 and counts["splits"] > 0
    state = prep.state
    assert state.n == volume_nodes(case) - counts["merges"] + counts["splits"]
    assert len(np.unique(state.particle_id)) == state.n
    assert len(state.velocity) == len(state.depth) == len(state.bed) == len(state.boundary) == state.n
    assert _inside(case, state)
    _volume_checks(prep, volume, momentum_tolerance=5e-3)


def volume_nodes(case):
    return simulation.prepare(case).state.n


# --------------------------------------------------------------------------- the cells series
def test_cli_writes_the_voronoi_cells_series(tmp_path):
    out = tmp_path / "run"
    result = CliRunner().invoke(main, ["run", "channel_contraction_sudden", "--out", str(out), "--quiet",
                                       "--set", "time.end=1", "--set", "time.output_interval=0.5"])
    assert result.exit_code == 0, result.output
    series = (out / "channel_contraction_sudden_cells.pvd").read_text()
    files = sorted(out.glob("channel_contraction_sudden_cells_*.vtu"))
    assert len(files) == 3 and all(f.name in series for f in files)
    mesh = meshio.read(files[-1])
    assert {block.type for block in mesh.cells} <= {"polygon", "quad", "triangle"}   # meshio names 3-, 4-gons
    n_cells = sum(len(block.data) for block in mesh.cells)
    for name in ("depth", "free_surface", "bed", "velocity", "particle_id"):
        values = np.concatenate(mesh.cell_data[name])
        assert len(values) == n_cells and np.all(np.isfinite(values))
    points = meshio.read(out / "channel_contraction_sudden_00002.vtu").points
    assert n_cells >= len(points)   # one polygon per node (more where a cell is cut in convex pieces)
    area = 0.0
    for block in mesh.cells:
        for polygon in block.data:
            x, y = mesh.points[polygon, 0], mesh.points[polygon, 1]
            area += 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)
    assert area == pytest.approx(100 * 80 + 100 * 20, rel=1e-12)


# --------------------------------------------------------------------------- limited viscosity
def _channel_errors(*overrides):
    """The channel dam break at 3 000 nodes to t = 30 s: its errors against Stoker, after the run has
    completed with its volumes checked."""
    case, prep, result, volume = run_case("dambreak_channel", ["particles.count=3000", "time.output_interval=30",
                                                            *overrides])
    assert result.status == "completed", result.message
    _volume_checks(prep, volume)
    return reference_errors(case, prep.method, prep.state)


def test_limited_viscosity_sharpens_without_new_oscillations():
    """Issue 4, item 5: the default (limited where nodes recede, alpha 1.5 / 1) against the source's
    unlimited Rusanov viscosity (alpha 1 both ways) at 3 000 nodes: E1 0.077 -> 0.060 and the
    total variation of depth on the axis not above the unlimited scheme's, within 1 % (0.8388 vs
    0.8386 since the vertex weights are kept between refreshes, 0.857 vs 0.867 before; the exact
    profile's is 0.75). Limiting where nodes approach too raised it to 0.95. Both without the
    vertex relaxation (issue 13), which these figures predate."""
    unlimited = _channel_errors("nvm.relax=0", "nvm.viscosity=rusanov", "nvm.alpha=1", "nvm.alpha_expansion=1")
    limited = _channel_errors("nvm.relax=0")
    assert limited["E1_axis"] <= 0.85 * unlimited["E1_axis"]
    assert limited["TV_axis"] <= 1.01 * unlimited["TV_axis"]
    assert unlimited["TV_reference"] == pytest.approx(0.75, rel=1e-3)
    assert limited["TV_axis"] >= limited["TV_reference"] - 0.02   # the measure sees the whole profile


def test_viscosity_switch_spares_a_smooth_compression_and_keeps_a_shock(tmp_path):
    """nvm.viscosity_switch (theta, 0.05 by default): where nodes approach, the viscosity takes the limited
    jump (the part of the velocity jump a linear field does not explain) unless the pair's depths differ
    by theta or more. A smooth compression on uniform water: the default's interior forces vanish
    (measured 2e-15 against 0.026 with the switch off); the nodes next to a 20 % depth step keep forces
    of the full jump's size."""
    from shallowsim.nvm.forces import limited_gradients, viscous_forces
    path = tmp_path / "box.yaml"
    path.write_text(textwrap.dedent(BOX.replace("END", "1.0").replace("NVM", "{}")))
    prep = simulation.prepare(load_case(path, []))
    method, pos = prep.method, prep.state.position
    cells = method.cells
    x = pos[:, 0] - 50.0   # u_x = -0.02 - 2e-4 x: compressive everywhere, and not uniformly (that nets to 0)
    velocity = np.ascontiguousarray(np.column_stack([-0.02 * x - 1e-4 * x * x, np.zeros(len(pos))]))
    interior = np.min(np.column_stack([pos, 100.0 - pos]), axis=1) > 3 * method.spacing
    grad = limited_gradients(cells.poly_start, cells.poly_vert, cells.label, pos, velocity)

    def force(depth, switch):
        return viscous_forces(cells.poly_start, cells.poly_vert, cells.x, cells.y, cells.label, pos, velocity,
                              depth, 9.81, 1.5, 1.0, 0.01 * method.spacing, grad, True, np.inf, switch)[interior]

    uniform = np.ones(len(pos))
    assert method.params.viscosity_switch == 0.05
    full = np.abs(force(uniform, 0.0)).max()
    assert full > 1e-3
    assert np.abs(force(uniform, 0.05)).max() <= 1e-10 * full
    left = pos[:, 0] < 50.0
    step = np.where(left, 1.2, 1.0)   # every pair across x = 50 differs by 20 % > theta
    assert np.all(np.diff(cells.poly_start) == 1)   # a convex box: one polygon per cell
    labels = [cells.label[cells.poly_vert[i]:cells.poly_vert[i + 1]] for i in range(len(pos))]
    across = np.array([np.any((labels[i] >= 0) & (left[np.maximum(labels[i], 0)] != left[i]))
                       for i in range(len(pos))])[interior]
    switched, off = np.abs(force(step, 0.05)).max(axis=1), np.abs(force(step, 0.0)).max(axis=1)
    assert np.all(switched[~across] <= 1e-10 * full)          # smooth on either side: spared
    # the step's pairs keep their full jump: as large as the whole field's (measured 22 x, 10 x off's)
    assert np.all(switched[across] >= full) and np.all(switched[across] >= off[across])


def test_viscosity_switch_sharpens_the_cylinder():
    """The cylinder (10 000 nodes, polar, t = 5 s), perturbation L1 against the radial reference: 0.579
    with the full jump where nodes approach, 0.507 with the switch (the default); the 5 cm front is a
    smooth compression until it steepens."""
    errors = {}
    for switch in (0.0, 0.05):
        case, prep, result = run_in_memory("cylindrical", [f"nvm.viscosity_switch={switch}"])
        assert result.status == "completed", result.message
        errors[switch] = reference_errors(case, prep.method, prep.state)["perturbation_L1"]
    assert errors[0.05] <= 0.53 and errors[0.0] >= 0.56


# --------------------------------------------------------------------------- the odd-even mode (issue 13)
def test_node_forces_miss_the_odd_even_mode_that_the_relaxation_damps(tmp_path):
    """On a hex lattice a depth alternating row to row pushes the mass-cell vertices but gives the
    interior nodes no force (the compatible force is a two-cell-wide central difference; measured
    1e-14 against vertex forces of O(10)): nothing would remove it. The relaxation velocity sees it,
    and is zero for a linear free surface (measured 1e-15), so a smooth slope is not diffused."""
    from shallowsim.nvm.forces import limited_gradients, vertex_forces, vertex_relaxation
    path = tmp_path / "box.yaml"
    path.write_text(textwrap.dedent(BOX.replace("END", "1.0").replace("NVM", "{}")))
    prep = simulation.prepare(load_case(path, []))   # the seeded lattice, not run
    method, pos = prep.method, prep.state.position
    mass, cells = method.mass, method.cells
    far = lambda p: np.min(np.column_stack([p, 100.0 - p]), axis=1) > 3 * method.spacing  # noqa: E731
    interior = far(pos)
    rows = np.unique(np.round(pos[interior, 1], 6))
    row = np.round((pos[:, 1] - rows[0]) / np.median(np.diff(rows))).astype(int)
    bed = np.zeros(len(mass.vertices))

    def forces(eta):
        f_v = vertex_forces(mass.poly_owner, mass.poly_vert, mass.vert_index, mass.vertices, eta, bed, 9.81)
        grad = limited_gradients(cells.poly_start, cells.poly_vert, cells.label, pos, eta[:, None])[:, 0, :]
        drift = vertex_relaxation(mass.poly_owner, mass.poly_vert, mass.vert_index, mass.vertices, pos, eta, grad,
                                  bed, np.ones(len(eta)), 9.81, 1.0 / method.spacing, method.spacing)
        return f_v, method.vertex_weights.scatter(f_v)[interior], drift[far(mass.vertices)]

    f_v, node_force, drift = forces(1.0 + 0.01 * (-1.0) ** row)
    assert np.abs(node_force).max() <= 1e-10 * np.abs(f_v).max()
    mode_drift = np.abs(drift).max()
    assert mode_drift > 1e-3
    f_v, node_force, drift = forces(1.0 + 0.002 * pos[:, 0] + 0.001 * pos[:, 1])
    assert np.abs(node_force).max() > 1e-3 * np.abs(f_v).max()     # the nodes do see a slope
    assert np.abs(drift).max() <= 1e-10 * mode_drift


def test_relaxation_removes_the_sharp_dam_break_wiggles():
    """Sharp dam (no ramp) at 3 000 nodes, Stoker: the relaxation (nvm.relax: 1) takes the total variation
    on the axis from 0.926 to 0.786 (exact 0.75: no wiggles left) and E1 from 0.0643 to 0.0568
    (10 000 nodes: 0.041 -> 0.034, TV 1.01 -> 0.81). (Before the vertex weights were kept between
    refreshes the plain scheme's figures were TV 1.034, E1 0.0668.)"""
    plain = _channel_errors("initial.depth.ramp=0", "nvm.relax=0")
    relaxed = _channel_errors("initial.depth.ramp=0", "nvm.relax=1")
    exact = relaxed["TV_reference"]
    assert exact == pytest.approx(0.75, rel=1e-3)
    assert plain["TV_axis"] > 1.15 * exact                       # the plateau's odd-even wiggles
    assert exact - 0.02 <= relaxed["TV_axis"] <= 1.1 * exact
    assert relaxed["E1_axis"] <= 0.06
    assert relaxed["E1_axis"] <= 0.9 * plain["E1_axis"]


def _cylinder_wiggles(prep, case) -> float:
    """Wiggles of depth on the 0 and 45 degree rays, through the front: the radial solution falls to
    a dip, rises to the front and falls, so any other extremum adds twice its height to the variation
    over those three monotone pieces. Relative to the column's disturbance (0.05 m); the larger ray."""
    from shallowsim.analysis import radial_solution
    r = np.linspace(0.0, 5.0 + 3.1 * prep.state.time, 1200)
    ref = np.interp(r, *(lambda s: (s.r, s.depth))(radial_solution(case, prep.state.time)))
    out = 0.0
    for angle in (0.0, 0.25 * np.pi):
        h = prep.method.sample_depth(prep.state, r[:, None] * np.array([[np.cos(angle), np.sin(angle)]]))
        dip = int(np.argmin(h[:np.argmax(ref)]))
        peak = dip + int(np.argmax(h[dip:]))
        cuts = [0, dip, peak, len(r) - 1]
        out = max(out, sum(np.sum(np.abs(np.diff(h[a:b + 1]))) - abs(h[b] - h[a]) for a, b in zip(cuts, cuts[1:])))
    return out / 0.05


def test_relaxation_removes_the_cylinder_ring_ripple():
    """Polar layout, 4 000 nodes, t = 3 s: ring-to-ring ripples inside the front add 0.084 of the
    disturbance to the variation without the relaxation, 0 with it (10 000 nodes, t = 5 s:
    perturbation L1 0.58 -> 0.54)."""
    wiggles = {}
    for name, sets in (("plain", ["nvm.relax=0"]), ("relaxed", ["nvm.relax=1"])):
        case, prep, result = run_in_memory("cylindrical", ["particles.count=4000", "time.end=3",
                                                           "time.output_interval=3", *sets])
        assert result.status == "completed", result.message
        wiggles[name] = _cylinder_wiggles(prep, case)
    assert wiggles["plain"] > 0.04
    assert wiggles["relaxed"] <= 0.01


def _weight_rows(w):
    """Each vertex's weights as (nodes, weights) by node, the zero entries (a row's padding) left out."""
    rows = []
    for q in range(len(w.offsets) - 1):
        nodes, inverse = np.unique(w.index[w.offsets[q]:w.offsets[q + 1]], return_inverse=True)
        summed = np.bincount(inverse, weights=w.weight[w.offsets[q]:w.offsets[q + 1]])
        rows.append((tuple(nodes[summed != 0]), summed[summed != 0]))
    return rows


def test_vertex_weights_are_computed_again_only_near_nodes_that_moved():
    """The vertices' natural-neighbour weights are computed again for new mass cells, and otherwise only
    in the rows near a node that has moved half of WEIGHTS_REFRESH (0.25) spacings since: on the
    channel at 2 000 nodes a small part of the rows per step. One node moved that far, all others
    where the weights were computed: the rows refreshed near it make the weights of every vertex
    those of a full computation (the rows it reaches and no more are stale)."""
    from shallowsim.nvm import solver as nvm_solver
    from shallowsim.nvm.interpolation import weights
    case = load_case("dambreak_channel", ["particles.count=2000", "time.end=10", "time.output_interval=10"], "nvm")
    prep = simulation.prepare(case)
    method, state = prep.method, prep.state
    result = run_loop(state, method, case.time, g=case.g, manning=case.manning, on_output=lambda s: None)
    assert result.status == "completed", result.message
    mass = method.mass
    vertices = len(mass.vertices)
    assert method.counts["vertex_weight_rows"] < 0.5 * result.steps * vertices   # measured: 2 % of rows per step

    def full():
        return weights(method.tri, mass.vertices, method._start_triangles(mass.hint_node), method.mode,
                       fixed_width=True)

    method._geometry(state)
    method.vertex_weights = kept = full()
    method._weights_basis = (mass, method._no_nodes, kept, state.position.copy())
    step = nvm_solver.WEIGHTS_REFRESH * method.spacing
    start = state.position.copy()
    state.position[:] = start + [0.45 * step, 0.0]          # everyone, below half the distance: kept
    method._update_depth(state)
    assert method.vertex_weights is kept
    state.position[:] = start
    state.position[7] += [0.0, 0.55 * step]
    method._geometry(state)
    rows = method.counts["vertex_weight_rows"]
    method._update_depth(state)
    assert 0 < method.counts["vertex_weight_rows"] - rows < 0.05 * vertices
    refreshed, exact = _weight_rows(method.vertex_weights), _weight_rows(full())
    assert [r[0] for r in refreshed] == [r[0] for r in exact]
    assert max(np.max(np.abs(a[1] - b[1])) for a, b in zip(refreshed, exact)) < 1e-12
    assert method._weights_basis[3][7] == pytest.approx(state.position[7])

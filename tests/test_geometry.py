"""Domains (geometry.py), lattice seeding (lattice.py) and SPH's wall ghosts (sph/walls.py)."""
import math

import numpy as np
import pytest

from shallowsim.geometry import Domain, clip_to_convex, points_in_polygon, polygon_centroid, self_intersection, signed_area
import sph_reference
from shallowsim import lattice
from shallowsim.lattice import seed_particles
from shallowsim.sph import walls
from shallowsim.sph.walls import mirror_particles

RECT = np.array([[0.0, 0.0], [100.0, 0.0], [100.0, 30.0], [0.0, 30.0]])
TRIANGLE = np.array([[0.0, 0.0], [50.0, 3.0], [17.0, 41.0]])
L_SHAPE = np.array([[0.0, 0.0], [60.0, 0.0], [60.0, 25.0], [25.0, 25.0], [25.0, 50.0], [0.0, 50.0]])
# 2000 m long, 80 m wide at x = 0 narrowing linearly to 40 m (centred) at x = 2000
NARROWING = np.array([[0.0, 0.0], [2000.0, 20.0], [2000.0, 60.0], [0.0, 80.0]])
# the sudden contraction: 80 m wide for x < 100, 20 m centred beyond (two re-entrant corners)
CONTRACTION = np.array([[0.0, 0.0], [100.0, 0.0], [100.0, 30.0], [200.0, 30.0], [200.0, 50.0], [100.0, 50.0],
                        [100.0, 80.0], [0.0, 80.0]])

DOMAINS = {"rectangle": (RECT, 3.3), "triangle": (TRIANGLE, 2.9), "l_shape": (L_SHAPE, 3.7),
           "narrowing": (NARROWING, 40.0), "contraction": (CONTRACTION, 4.1)}


# --------------------------------------------------------------------------- polygons
def test_signed_area_and_centroid():
    assert signed_area(RECT) == 3000.0
    assert signed_area(RECT[::-1]) == -3000.0
    a, c = polygon_centroid(L_SHAPE)
    assert a == pytest.approx(60 * 25 + 25 * 25, rel=1e-14)
    # L = rectangle 60 x 25 (centroid (30, 12.5)) + square 25 x 25 above (centroid (12.5, 37.5))
    expected = (1500 * np.array([30.0, 12.5]) + 625 * np.array([12.5, 37.5])) / 2125
    assert np.allclose(c, expected, rtol=0, atol=1e-12)
    a_cw, c_cw = polygon_centroid(L_SHAPE[::-1])
    assert a_cw == pytest.approx(a, rel=1e-14) and np.allclose(c_cw, c, atol=1e-12)


def test_points_in_polygon_inside_outside_on_edge():
    pts = np.array([
        [10.0, 10.0],    # inside the lower bar
        [10.0, 40.0],    # inside the upper bar
        [40.0, 40.0],    # in the notch: outside
        [-1.0, 10.0],    # outside left
        [30.0, 0.0],     # on the bottom edge
        [25.0, 37.0],    # on the re-entrant vertical edge
        [42.0, 25.0],    # on the re-entrant horizontal edge
        [25.0, 25.0],    # the re-entrant vertex
        [0.0, 0.0],      # a convex vertex
        [60.0, 25.000001],  # just outside, above a convex corner
        [59.999999, 24.999999],  # just inside
    ])
    got = points_in_polygon(pts, L_SHAPE)
    assert got.tolist() == [True, True, False, False, True, True, True, True, True, False, True]
    # orientation of the polygon does not matter
    assert points_in_polygon(pts, L_SHAPE[::-1].copy()).tolist() == got.tolist()


def test_self_intersection():
    bow_tie = np.array([[0.0, 0.0], [1.0, 1.0], [1.0, 0.0], [0.0, 1.0]])
    hit = self_intersection(bow_tie)
    assert hit is not None and set(hit) == {0, 2}
    for poly in (RECT, TRIANGLE, L_SHAPE, NARROWING, CONTRACTION):
        assert self_intersection(poly) is None
    # a vertex touching a non-adjacent edge is also not simple
    touching = np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 4.0], [2.0, 0.0], [0.0, 4.0]])
    assert self_intersection(touching) is not None


def test_domain_is_stored_counter_clockwise_with_edge_kinds_following():
    kinds = ["wall", "inflow", "wall", "outflow"]           # edge k runs from vertex k to k + 1
    cw = RECT[::-1].copy()                                    # (0,30) (100,30) (100,0) (0,0)
    d = Domain(2, cw, list(kinds))
    assert signed_area(d.vertices) == pytest.approx(3000.0)
    assert d.area == pytest.approx(3000.0)
    # each edge keeps its kind: compare as unordered segments
    def segment_kinds(verts, ks):
        return {frozenset(map(tuple, (verts[k], verts[(k + 1) % len(verts)]))): ks[k] for k in range(len(verts))}
    assert segment_kinds(d.vertices, d.edge_kinds) == segment_kinds(cw, kinds)
    # inward normals point into the domain
    for p0, p1, n in d.edges():
        mid = 0.5 * (p0 + p1) + 1e-3 * n
        assert d.contains(mid[None, :])[0]
        assert abs(np.dot(n, p1 - p0)) < 1e-12 and np.linalg.norm(n) == pytest.approx(1.0)
    ccw = Domain(2, RECT.copy())
    assert np.array_equal(ccw.vertices, RECT) and ccw.edge_kinds == ["wall"] * 4


def test_is_rectangle():
    assert Domain(2, RECT).is_rectangle
    assert Domain(2, RECT[::-1].copy()).is_rectangle
    assert Domain(2, np.roll(RECT, 1, axis=0)).is_rectangle
    assert not Domain(2, TRIANGLE).is_rectangle
    assert not Domain(2, L_SHAPE).is_rectangle
    assert not Domain(2, NARROWING).is_rectangle
    rhombus = np.array([[0.0, 0.0], [2.0, 0.0], [3.0, 1.0], [1.0, 1.0]])
    assert not Domain(2, rhombus).is_rectangle
    assert not Domain.interval(0.0, 1.0).is_rectangle


def test_clip_to_convex_area():
    # the L shape clipped by the triangle (0,0) (60,0) (0,60): the triangle's part in the L is the
    # triangle minus the notch piece {x > 25, y > 25, x + y < 60}, a right triangle with legs 10
    tri = np.array([[0.0, 0.0], [60.0, 0.0], [0.0, 60.0]])
    piece = clip_to_convex(L_SHAPE, tri)
    area, _ = polygon_centroid(piece)
    # and the upper bar is cut at y = 50 too: the triangle part above y = 50 is {y > 50, x + y < 60}, legs 10
    expected = 0.5 * 60 * 60 - 0.5 * 10 * 10 - 0.5 * 10 * 10
    assert area == pytest.approx(expected, rel=1e-13)
    # the unit square clipped by the triangle (0,0) (2,0) (0,1.5): the hypotenuse 0.75 x + y = 1.5 cuts off
    # the corner triangle (2/3, 1) (1, 1) (1, 0.75), legs 1/3 and 1/4
    sq = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    cut = clip_to_convex(sq, np.array([[0.0, 0.0], [2.0, 0.0], [0.0, 1.5]]))
    assert polygon_centroid(cut)[0] == pytest.approx(1.0 - 1.0 / 24.0, rel=1e-13)
    # disjoint: empty
    assert len(clip_to_convex(sq, np.array([[5.0, 5.0], [6.0, 5.0], [5.0, 6.0]]))) == 0


# --------------------------------------------------------------------------- seeding
@pytest.mark.parametrize("layout", ["square", "hex", "polar"])
@pytest.mark.parametrize("name", list(DOMAINS))
def test_seeding_tiles_the_domain(name, layout):
    verts, spacing = DOMAINS[name]
    domain = Domain(2, verts)
    for center in (None, np.array([7.1, 9.3])):           # polar: default centre and an off-centre one
        if center is not None and (layout != "polar" or name == "contraction"):  # (slow; see the regression below)
            continue
        seeding = seed_particles(domain, spacing, layout, center=center)
        assert seeding.area.sum() == pytest.approx(domain.area, rel=1e-12)
        assert len(seeding.position) == len(seeding.area)
        assert np.all(domain.contains(seeding.position)), "a particle lies outside the domain"
        # no particle much smaller than a full cell (slivers are merged below a third of one)
        full = np.median(seeding.area)
        assert seeding.area.min() >= full / 3.0 * (1 - 1e-9)
        # and the cell count is about area / spacing^2 (nothing lost, nothing duplicated)
        assert 0.6 < len(seeding.area) * spacing**2 / domain.area < 1.6


@pytest.mark.parametrize("layout", ["square", "hex", "polar"])
@pytest.mark.parametrize("name", list(DOMAINS))
def test_cells_clipped_in_whole_arrays_are_the_cell_by_cell_ones(name, layout):
    """The seeding's clip, whole-array for the cells well inside, gives exactly the areas and centroids
    of clipping every cell on its own, rotated cells (not axis-aligned boxes) included."""
    verts, spacing = DOMAINS[name]
    domain = Domain(2, verts)
    cells = lattice._polar_cells(domain, spacing, None) if layout == "polar" else \
        lattice._lattice_cells(domain, spacing, layout)[0]
    turn = np.array([[math.cos(0.3), -math.sin(0.3)], [math.sin(0.3), math.cos(0.3)]])
    centre = domain.vertices.mean(axis=0)
    for cell_set in (cells, [(c - centre) @ turn.T * 0.7 + centre for c in cells]):
        positions, areas, kept = lattice._clip_cells(domain, cell_set, return_kept=True)
        tiny = 1e-14 * max(domain.area, 1.0)
        inside = np.logical_and.reduceat(domain.contains(np.concatenate(cell_set)),
                                         np.cumsum([0] + [len(c) for c in cell_set[:-1]]))
        one_by_one = [lattice._clip_cell(domain, c, all_in) for c, all_in in zip(cell_set, inside)]
        want = [k for k, (a, _) in enumerate(one_by_one) if a > tiny]
        assert kept.tolist() == want and len(want) > 20
        np.testing.assert_array_equal(areas, [one_by_one[k][0] for k in want])
        np.testing.assert_array_equal(positions, [one_by_one[k][1] for k in want])


def test_polar_seeding_keeps_centroids_inside_at_a_reentrant_corner():
    """Regression: a polar cell straddling the re-entrant corner (100, 30) had its (clipped, L-shaped)
    centroid outside the fluid; it is now pulled just inside, and the areas still tile the domain."""
    verts = np.array([[80.0, 0.0], [100.0, 0.0], [100.0, 30.0], [120.0, 30.0], [120.0, 50.0], [100.0, 50.0],
                      [100.0, 60.0], [80.0, 60.0]])
    domain = Domain(2, verts)
    s = seed_particles(domain, 3.3, "polar", center=np.array([7.1, 9.3]))
    assert np.all(domain.contains(s.position))
    assert s.area.sum() == pytest.approx(domain.area, rel=1e-12)
    # the moved particle sits within a hundredth of a spacing of the corner's walls, not on them
    lo_corner = np.linalg.norm(s.position - [100.0, 30.0], axis=1)
    assert lo_corner.min() < 3.3


def test_polar_rings_are_centred_and_equal():
    """On a disc-like square far larger than the rings, ring k has round(2 pi k) cells of area spacing^2 (about)."""
    domain = Domain(2, np.array([[-20.0, -20.0], [20.0, -20.0], [20.0, 20.0], [-20.0, 20.0]]))
    s = seed_particles(domain, 2.0, "polar", center=np.zeros(2))
    r = np.linalg.norm(s.position, axis=1)
    assert r.min() < 1e-12                                  # the centre disc, centroid at the centre
    # radius spacing / 2, polygonised on the 6 sector edges of ring 1: a regular hexagon
    assert s.area[np.argmin(r)] == pytest.approx(1.5 * math.sqrt(3.0) * 1.0**2, rel=1e-12)
    ring3 = (r > 5.0) & (r < 7.0)
    assert ring3.sum() == round(2 * math.pi * 3)
    assert np.allclose(s.area[ring3], 2 * math.pi * 3 * 4.0 / ring3.sum(), rtol=0.02)


def test_seeding_tiles_after_orientation_change():
    a = seed_particles(Domain(2, L_SHAPE), 3.7, "hex")
    b = seed_particles(Domain(2, L_SHAPE[::-1].copy()), 3.7, "hex")
    assert len(a.area) == len(b.area) and b.area.sum() == pytest.approx(a.area.sum(), rel=1e-13)


def test_square_lattice_on_rectangle_is_regular():
    domain = Domain(2, RECT)
    s = seed_particles(domain, 5.0, "square")
    assert len(s.area) == 20 * 6
    assert np.allclose(s.area, 25.0, rtol=1e-13)
    xs, ys = np.unique(np.round(s.position[:, 0], 9)), np.unique(np.round(s.position[:, 1], 9))
    assert np.allclose(xs, 2.5 + 5.0 * np.arange(20)) and np.allclose(ys, 2.5 + 5.0 * np.arange(6))


@pytest.mark.parametrize("count,expected", [(10080, 10080), (2800, 2800), (7, 7), (10000, 9996)])
def test_square_lattice_hits_the_requested_count(count, expected):
    # the 1000 m x 75 m channel of dambreak_channel_sph: 10080 = 28 rows x 360 columns, 2800 = 14 x 200,
    # 7 = 1 x 7; 10000 is not a multiple of 27 or 28 (the rows near 75 / spacing): 28 x 357 = 9996 is closest
    domain = Domain(2, np.array([[0.0, 0.0], [1000.0, 0.0], [1000.0, 75.0], [0.0, 75.0]]) - [500.0, 37.5])
    spacing = math.sqrt(domain.area / count)
    s = seed_particles(domain, spacing, "square", count=count)
    assert len(s.area) == expected
    assert s.area.sum() == pytest.approx(domain.area, rel=1e-12)
    assert np.ptp(s.area) <= 1e-10 * s.area.max()           # all cells equal (shoelace round-off at |x| ~ 500)
    assert np.all(domain.contains(s.position))


def test_interval_seeding_gives_cell_centres():
    d = Domain.interval(-500.0, 500.0)
    s = seed_particles(d, 2.0, "square")
    assert len(s.area) == 500
    assert np.allclose(s.position[:, 0], -499.0 + 2.0 * np.arange(500), rtol=0, atol=1e-12)
    assert np.all(s.position[:, 1] == 0.0)
    assert np.allclose(s.area, 2.0, rtol=1e-14) and s.area.sum() == pytest.approx(1000.0, rel=1e-14)
    # a spacing that does not divide the length is adjusted to the nearest one that does
    s = seed_particles(Domain.interval(0.0, 10.0), 3.0, "square")
    assert len(s.area) == 3 and np.allclose(s.position[:, 0], [10 / 6, 5.0, 50 / 6]) and s.spacing == 10 / 3
    assert Domain.interval(0.0, 10.0).area == 10.0


# --------------------------------------------------------------------------- walls: ghosts
def _random_inside(domain, n, rng):
    lo, hi = domain.bounds
    pts = rng.uniform(lo, hi, size=(4 * n, 2))
    return pts[domain.contains(pts)][:n]


def _reflect(p, v, p0, n):
    d = (p - p0) @ n
    return p - 2 * d * n, v - 2 * (v @ n) * n


def test_mirror_rectangle():
    rng = np.random.default_rng(3)
    domain = Domain(2, np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 4.0], [0.0, 4.0]]))
    radius = 1.3
    pos = _random_inside(domain, 800, rng)
    # make sure there are particles in every corner square
    pos = np.vstack([pos, [[0.2, 0.3], [9.5, 0.1], [9.9, 3.9], [0.6, 3.1]]])
    vel = rng.normal(size=pos.shape)
    gp, gv, src = mirror_particles(domain, pos, vel, radius)
    assert len(gp) == len(gv) == len(src)
    assert not np.any(domain.contains(gp)), "a ghost lies inside the domain"
    expected = []
    walls = [(np.array([0.0, 0.0]), np.array([0.0, 1.0])), (np.array([10.0, 0.0]), np.array([-1.0, 0.0])),
             (np.array([10.0, 4.0]), np.array([0.0, -1.0])), (np.array([0.0, 4.0]), np.array([1.0, 0.0]))]
    for i, (p, v) in enumerate(zip(pos, vel)):
        near = [(p0, n) for p0, n in walls if (p - p0) @ n < radius]
        for p0, n in near:
            expected.append((i, *_reflect(p, v, p0, n)))
        if len(near) == 2:                       # a corner: the point reflection as well
            (a0, an), (b0, bn) = near
            q, w = _reflect(*_reflect(p, v, a0, an), b0, bn)
            corner = {(0.0, 0.0), (10.0, 0.0), (10.0, 4.0), (0.0, 4.0)}
            c = next(np.array(c) for c in corner if np.allclose(2 * np.array(c) - p, q))
            assert np.allclose(q, 2 * c - p) and np.allclose(w, -v)
            expected.append((i, q, w))
    assert len(gp) == len(expected)
    got = {(int(s), tuple(np.round(x, 9)), tuple(np.round(u, 9))) for s, x, u in zip(src, gp, gv)}
    want = {(i, tuple(np.round(x, 9)), tuple(np.round(u, 9))) for i, x, u in expected}
    assert got == want
    # slip: normal velocity reversed, tangential kept (checked through the reflection above), speed kept
    assert np.allclose(np.linalg.norm(gv, axis=1), np.linalg.norm(vel[src], axis=1))


def test_mirror_respects_edge_kinds():
    domain = Domain(2, np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 4.0], [0.0, 4.0]]),
                    ["wall", "outflow", "wall", "wall"])
    pos = np.array([[9.5, 2.0], [9.5, 0.5]])
    gp, _, src = mirror_particles(domain, pos, np.zeros_like(pos), 1.0)
    # no ghost across x = 10; the bottom wall still mirrors the second one, no corner ghost
    assert np.all(gp[:, 0] < 10.0)
    assert gp.tolist() == [[9.5, -0.5]] and src.tolist() == [1]


def test_mirror_interval():
    d = Domain.interval(0.0, 10.0)
    pos = np.array([[0.3, 0.0], [5.0, 0.0], [9.0, 0.0], [9.8, 0.0]])
    vel = np.array([[-1.0, 0.0], [2.0, 0.0], [3.0, 0.0], [0.5, 0.0]])
    gp, gv, src = mirror_particles(d, pos, vel, 1.5)
    order = np.argsort(gp[:, 0])
    assert np.allclose(gp[order, 0], [-0.3, 10.2, 11.0])
    assert np.allclose(gv[order, 0], [1.0, -0.5, -3.0])
    assert src[order].tolist() == [0, 3, 2]


@pytest.mark.parametrize("verts", [L_SHAPE, CONTRACTION], ids=["l_shape", "contraction"])
def test_mirror_non_convex(verts):
    rng = np.random.default_rng(5)
    domain = Domain(2, verts)
    radius = 3.0
    pos = _random_inside(domain, 3000, rng)
    vel = rng.normal(size=pos.shape)
    gp, gv, src = mirror_particles(domain, pos, vel, radius)
    assert len(gp) > 0
    assert not np.any(domain.contains(gp)), "a ghost landed inside the fluid"
    # every ghost is a reflection of its source across one wall line, or a point reflection at a convex corner
    p, v = pos[src], vel[src]
    ok = np.zeros(len(gp), dtype=bool)
    for p0, p1, n in domain.edges():
        d = (p - p0) @ n
        r, u = p - 2 * d[:, None] * n, v - 2 * (v @ n)[:, None] * n
        ok |= np.all(np.isclose(r, gp, atol=1e-9), axis=1) & np.all(np.isclose(u, gv, atol=1e-12), axis=1)
    for c in domain.vertices:
        ok |= np.all(np.isclose(2 * c - p, gp, atol=1e-9), axis=1) & np.all(np.isclose(-v, gv, atol=1e-12), axis=1)
    assert np.all(ok)
    # and each is within the radius of its source's wall: |ghost - source| < 2 radius (sqrt 2 times at corners)
    assert np.all(np.linalg.norm(gp - p, axis=1) < 2 * math.sqrt(2) * radius)
    # a particle near a wall, far from corners, gets exactly its one mirror
    probe = np.array([[12.0, 1.0]])
    g, u, s = mirror_particles(domain, probe, np.array([[1.0, -2.0]]), radius)
    assert np.allclose(g, [[12.0, -1.0]]) and np.allclose(u, [[1.0, 2.0]]) and s.tolist() == [0]


def test_mirror_discards_ghosts_landing_in_the_fluid_beyond_a_thin_wall():
    """A 2 m thick wall hangs from the top of a 40 m x 20 m basin: with a 3 m mirror radius, a particle 2.5 m
    from one face is mirrored 0.5 m beyond the other face, into the fluid; that ghost must be dropped."""
    verts = np.array([[0.0, 0.0], [40.0, 0.0], [40.0, 20.0], [21.0, 20.0], [21.0, 5.0], [19.0, 5.0],
                      [19.0, 20.0], [0.0, 20.0]])
    domain = Domain(2, verts)
    pos = np.array([[16.5, 12.0], [23.5, 12.0], [18.0, 12.0], [10.0, 10.0]])
    vel = np.array([[1.0, 0.5], [-1.0, 0.5], [1.0, 0.0], [0.0, 0.0]])
    gp, gv, src = mirror_particles(domain, pos, vel, 3.0)
    assert not np.any(domain.contains(gp))
    assert 0 not in src and 1 not in src and 3 not in src            # their mirrors would be fluid / none
    assert np.allclose(gp[src == 2], [[20.0, 12.0]]) and np.allclose(gv[src == 2], [[-1.0, 0.0]])
    # the random check on this domain as well
    rng = np.random.default_rng(8)
    pos = _random_inside(domain, 2000, rng)
    gp, _, _ = mirror_particles(domain, pos, rng.normal(size=pos.shape), 3.0)
    assert len(gp) > 0 and not np.any(domain.contains(gp))


@pytest.mark.parametrize("verts", [L_SHAPE, CONTRACTION, TRIANGLE], ids=["l_shape", "contraction", "triangle"])
def test_compiled_ghosts_are_the_whole_array_ones(verts):
    """The compiled wall loop gives the ghosts, reflections and sources of the whole-array reference, in
    the same order, on non-convex and acute-cornered domains and with an open edge."""
    rng = np.random.default_rng(11)
    for kinds in (None, ["outflow"] + ["wall"] * (len(verts) - 1)):
        domain = Domain(2, verts, kinds)
        pos = _random_inside(domain, 3000, rng)
        got = walls.ghosts(domain, pos, 2.5)
        want = sph_reference.wall_ghosts(domain, pos, 2.5)
        assert len(got[2]) > 100
        np.testing.assert_array_equal(got[2], want[2])
        np.testing.assert_allclose(got[0], want[0], rtol=0, atol=1e-12)
        np.testing.assert_allclose(got[1], want[1], rtol=0, atol=1e-14)


# --------------------------------------------------------------------------- walls: reflection
def test_reflect_inside_interval():
    d = Domain.interval(0.0, 10.0)
    pos = np.array([[-0.5, 0.0], [4.0, 0.0], [10.2, 0.0], [-0.1, 0.0], [10.1, 0.0]])
    vel = np.array([[-2.0, 0.0], [1.0, 0.0], [3.0, 0.0], [0.5, 0.0], [-0.4, 0.0]])
    n = d.reflect_inside(pos, vel)
    assert n == 4
    assert np.allclose(pos[:, 0], [0.5, 4.0, 9.8, 0.1, 9.9])
    # outward normal velocity reversed; the inside particle untouched; those already moving back in keep their sign
    assert np.allclose(vel[:, 0], [2.0, 1.0, -3.0, 0.5, -0.4])


def test_reflect_inside_rectangle():
    d = Domain(2, np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 5.0], [0.0, 5.0]]))
    pos = np.array([[3.0, -0.1], [10.4, 2.0], [5.0, 5.3], [-0.1, -0.2], [10.3, 5.2], [4.0, 4.0]])
    vel = np.array([[1.0, -2.0], [3.0, 1.0], [0.5, 0.7], [-1.0, -2.0], [1.0, 1.0], [1.0, 1.0]])
    n = d.reflect_inside(pos, vel)
    assert n == 5
    assert np.allclose(pos, [[3.0, 0.1], [9.6, 2.0], [5.0, 4.7], [0.1, 0.2], [9.7, 4.8], [4.0, 4.0]])
    assert np.allclose(vel, [[1.0, 2.0], [-3.0, 1.0], [0.5, -0.7], [1.0, 2.0], [-1.0, -1.0], [1.0, 1.0]])
    assert np.all(d.contains(pos))
    assert d.reflect_inside(pos, vel) == 0


def test_reflect_inside_non_convex():
    d = Domain(2, CONTRACTION)
    # crossed the wall below the narrow part, just past the re-entrant corner (100, 30)
    pos = np.array([[100.3, 29.0], [99.0, 80.5], [150.0, 29.5]])
    vel = np.array([[2.0, -1.0], [0.0, 1.0], [1.0, -1.0]])
    d.reflect_inside(pos, vel)
    assert np.all(d.contains(pos))
    assert np.allclose(pos, [[99.7, 29.0], [99.0, 79.5], [150.0, 30.5]])
    assert np.allclose(vel, [[-2.0, -1.0], [0.0, -1.0], [1.0, 1.0]])

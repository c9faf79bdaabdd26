"""NVM geometry (SPEC §3): restricted Delaunay triangulation and its flip repair, clipped Voronoi cells,
natural-neighbour interpolation, the Green-theorem gradient and the mass cells.

Node sets are the solver's own (wall nodes + interior lattice) or random points, on convex and
non-convex domains, including the degenerate square lattice (four cocircular nodes per Voronoi vertex).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest
from scipy.spatial import ConvexHull, Delaunay, cKDTree

from shallowsim import simulation
from shallowsim.case import parse_case
from shallowsim.geometry import Domain, points_in_polygon
from shallowsim.nvm import geometry as geo
from shallowsim.nvm import seeding
from shallowsim.nvm.interpolation import LAPLACE, SIBSON, interpolate_fields, weights
from shallowsim.nvm.masscells import CORNER, INTERIOR, MassCells
from shallowsim.nvm.remap import remap_volumes

SQUARE = Domain(2, np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]]))
L_SHAPE = Domain(2, np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 4.0], [4.0, 4.0], [4.0, 10.0], [0.0, 10.0]]))
CONTRACTION = Domain(2, np.array([[0.0, -40.0], [100.0, -40.0], [100.0, -10.0], [200.0, -10.0], [200.0, 10.0],
                                  [100.0, 10.0], [100.0, 40.0], [0.0, 40.0]]))
TRAPEZOID = Domain(2, np.array([[0.0, -5.0], [20.0, -2.0], [20.0, 2.0], [0.0, 5.0]]))
CHANNEL = Domain(2, np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 1.0], [0.0, 1.0]]))   # wall nodes only
_c, _s = math.cos(0.3), math.sin(0.3)
TILTED = Domain(2, np.array([[0.0, 0.0], [8 * _c, 8 * _s], [8 * _c - 5 * _s, 8 * _s + 5 * _c], [-5 * _s, 5 * _c]]))


@dataclass
class Mesh:
    domain: Domain
    spacing: float
    points: np.ndarray
    n_boundary: int
    pieces: list
    packed: tuple
    convex: bool
    tri: geo.Triangulation
    cells: geo.VoronoiCells


def build(domain, spacing, layout="hex", jitter=0.0, inner=None, seed=0) -> Mesh:
    """Wall nodes (corners included) + an interior lattice (or the given interior points)."""
    bnd, _, _ = seeding.boundary_nodes(domain, spacing)
    if inner is None:
        inner = seeding.interior_lattice(domain, spacing, layout, None, jitter, seed)
    pts = np.ascontiguousarray(np.concatenate([bnd, np.asarray(inner, dtype=float).reshape(-1, 2)]))
    pieces = geo.convex_pieces(domain)
    packed = geo.pieces_arrays(pieces)
    convex = len(pieces) == 1
    tri = geo.triangulate(pts, domain, convex)
    cells = geo.voronoi_cells(tri, packed, spacing)
    return Mesh(domain, spacing, pts, len(bnd), pieces, packed, convex, tri, cells)


def random_square(seed=1, n=150) -> Mesh:
    rng = np.random.default_rng(seed)
    return build(SQUARE, 0.7, inner=rng.uniform(0.05, 9.95, (n, 2)))


MESHES = {
    "random": lambda: random_square(),
    "hex": lambda: build(SQUARE, 0.7, "hex"),
    "square": lambda: build(SQUARE, 0.5, "square"),          # cocircular: degenerate Voronoi vertices
    "square_jitter": lambda: build(SQUARE, 0.5, "square", jitter=0.2),
    "collinear_walls": lambda: build(CHANNEL, 0.5, "square", inner=np.empty((0, 2))),
    "collinear_rows": lambda: build(CHANNEL, 0.25, "square"),
    "tilted": lambda: build(TILTED, 0.6, "hex", jitter=0.1),
    "l_shape": lambda: build(L_SHAPE, 0.6, "hex", jitter=0.1),
    "l_shape_square": lambda: build(L_SHAPE, 0.5, "square"),
    "contraction": lambda: build(CONTRACTION, 4.0, "hex"),
    "contraction_square": lambda: build(CONTRACTION, 5.0, "square"),
    "contraction_square4": lambda: build(CONTRACTION, 4.0, "square"),   # lattice bisector on the cut x = 100
    "contraction_jitter": lambda: build(CONTRACTION, 3.3, "hex", jitter=0.25, seed=3),
    "trapezoid": lambda: build(TRAPEZOID, 0.5, "hex", jitter=0.1),
}
_cache: dict[str, Mesh] = {}


def mesh(name) -> Mesh:
    if name not in _cache:
        _cache[name] = MESHES[name]()
    return _cache[name]


# --------------------------------------------------------------------------- helpers
def polygons(cells):
    """(owner, vertices (k, 2), labels (k,)) of every cell polygon."""
    for p in range(len(cells.poly_owner)):
        s, e = cells.poly_vert[p], cells.poly_vert[p + 1]
        yield int(cells.poly_owner[p]), np.column_stack([cells.x[s:e], cells.y[s:e]]), cells.label[s:e]


def segment_distance(pts, a, b):
    pts = np.atleast_2d(pts)
    e = b - a
    t = np.clip((pts - a) @ e / (e @ e), 0.0, 1.0)
    return np.linalg.norm(pts - (a + t[:, None] * e), axis=1)


def wall_distances(domain, pts):
    """(P, M) distance of each point to each domain edge."""
    v = domain.vertices
    return np.column_stack([segment_distance(pts, v[k], v[(k + 1) % len(v)]) for k in range(len(v))])


def segments_cross(p, q, a, b):
    """Proper crossing of segments p-q and a-b (not touching at end points), vectorised over p, q."""
    def orient(u, v, w):
        return (v[..., 0] - u[..., 0]) * (w[..., 1] - u[..., 1]) - (v[..., 1] - u[..., 1]) * (w[..., 0] - u[..., 0])
    scale = 1e-12 * np.sum((b - a) ** 2)
    d1, d2 = orient(a, b, p), orient(a, b, q)
    d3, d4 = orient(p, q, a), orient(p, q, b)
    return (d1 * d2 < -scale ** 2) & (d3 * d4 < -scale ** 2)


def triangle_areas(points, simplices):
    a, b, c = points[simplices[:, 0]], points[simplices[:, 1]], points[simplices[:, 2]]
    return 0.5 * ((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]))


def start_triangles(tri, query):
    _, nearest = cKDTree(tri.points).query(query)
    return np.ascontiguousarray(np.maximum(tri.node_tri[nearest], 0))


def delaunay_edges(tri):
    owner = np.repeat(np.arange(tri.n), np.diff(tri.nbr_offsets))
    keep = owner < tri.nbrs
    return owner[keep], tri.nbrs[keep]


def assert_valid_triangulation(tri, domain, rtol=1e-10):
    """Counter-clockwise triangles covering the domain, consistent neighbours, empty circumcircles."""
    pts, simp, nbr = tri.points, tri.simplices, tri.neighbors
    area = triangle_areas(pts, simp)
    assert np.all(area > 0)
    assert abs(area.sum() - domain.area) <= 1e-12 * domain.area
    assert len(np.unique(simp)) == tri.n                       # every node is a vertex
    t, k = np.nonzero(nbr >= 0)
    u = nbr[t, k]
    b, c = simp[t, (k + 1) % 3], simp[t, (k + 2) % 3]
    assert np.all(np.any(nbr[u] == t[:, None], axis=1))          # neighbours are mutual
    assert np.all(np.sum((simp[u] == b[:, None]) | (simp[u] == c[:, None]), axis=1) == 2)   # sharing edge b-c
    d = simp[u].sum(axis=1) - b - c
    # the vertex across an interior edge is never strictly inside the circumcircle (relative tolerance)
    dist2 = np.sum((pts[d] - tri.circumcentre[t]) ** 2, axis=1)
    assert np.all(dist2 >= tri.radius2[t] * (1 - rtol)), np.min(dist2 / tri.radius2[t])
    # the triangles without a neighbour across an edge lie on the walls
    wall_t, wall_k = np.nonzero(nbr < 0)
    mid = 0.5 * (pts[simp[wall_t, (wall_k + 1) % 3]] + pts[simp[wall_t, (wall_k + 2) % 3]])
    assert np.all(np.min(wall_distances(domain, mid), axis=1) <= 1e-9 * np.max(np.ptp(pts, axis=0)))
    # the circumcircle data belongs to the triangles
    for k in range(3):
        assert np.allclose(np.sum((pts[simp[:, k]] - tri.circumcentre) ** 2, axis=1), tri.radius2,
                           rtol=1e-9, atol=0)


# --------------------------------------------------------------------------- 1. Voronoi cells tile the domain
def check_cells(m: Mesh):
    cells, dom, s = m.cells, m.domain, m.spacing
    scale = float(np.max(np.ptp(dom.vertices, axis=0)))
    tol = 1e-9 * s
    # areas: a partition of the domain, every cell non-empty
    assert abs(cells.area.sum() - dom.area) <= 1e-12 * dom.area
    assert np.all(cells.area > 0)
    assert len(cells.area) == len(m.points)
    delaunay = set(zip(*delaunay_edges(m.tri)))
    segments = {}                       # (i, j) -> list of (start, end) of i's edges labelled j
    internal = {}                       # i -> list of i's edges on cuts between convex pieces
    wall_length = np.zeros(len(dom.vertices))
    for owner, xy, lab in polygons(cells):
        # every polygon convex, counter-clockwise, inside the domain
        nxt = np.roll(xy, -1, axis=0)
        e = nxt - xy
        cross = e[:, 0] * np.roll(e[:, 1], -1) - e[:, 1] * np.roll(e[:, 0], -1)
        assert np.all(cross >= -1e-12 * s * s)
        assert np.all(points_in_polygon(np.ascontiguousarray(xy), dom.vertices))
        if m.convex:
            assert not np.any(lab == geo.INTERNAL)
        for k in range(len(xy)):
            a, b, label = xy[k], nxt[k], int(lab[k])
            length = np.linalg.norm(b - a)
            if label >= 0:
                assert label != owner
                assert (min(owner, label), max(owner, label)) in delaunay
                if length > tol:
                    segments.setdefault((owner, label), []).append((a, b))
            elif label == geo.INTERNAL:
                if length > tol:
                    internal.setdefault(owner, []).append((a, b))
            else:
                w = -1 - label
                assert 0 <= w < len(dom.vertices)
                d = segment_distance(np.array([a, b]), dom.vertices[w], dom.vertices[(w + 1) % len(dom.vertices)])
                assert np.all(d <= 1e-12 * scale), (owner, w, d)
                wall_length[w] += length
    # every neighbour edge is the reverse edge in the neighbour's cell: the same segment
    for (i, j), segs in segments.items():
        back = segments.get((j, i))
        assert back is not None, f"edge {i}->{j} has no reverse"
        assert len(back) == len(segs)
        for a, b in segs:
            assert any(np.linalg.norm(a - d) <= tol and np.linalg.norm(b - c) <= tol for c, d in back), (i, j)
    # a cut edge is not an edge of the cell: the same cell continues on the other side of the cut
    for i, segs in internal.items():
        for a, b in segs:
            assert any(np.linalg.norm(a - d) <= tol and np.linalg.norm(b - c) <= tol for c, d in internal[i]), \
                f"cell {i} ends on a cut between convex pieces at {a}-{b}: the neighbour across is not labelled"
    # the walls are covered exactly once
    v = dom.vertices
    lengths = np.linalg.norm(np.roll(v, -1, axis=0) - v, axis=1)
    assert np.allclose(wall_length, lengths, rtol=1e-12, atol=0)
    # no overlaps, no holes: random points lie in exactly one polygon
    lo, hi = dom.bounds
    rng = np.random.default_rng(7)
    sample = rng.uniform(lo, hi, (3000, 2))
    sample = np.ascontiguousarray(sample[points_in_polygon(sample, dom.vertices)])
    count = np.zeros(len(sample), dtype=int)
    for _, xy, _ in polygons(cells):
        e = np.roll(xy, -1, axis=0) - xy
        rel = sample[:, None, :] - xy[None, :, :]
        side = e[None, :, 0] * rel[:, :, 1] - e[None, :, 1] * rel[:, :, 0]
        real = np.linalg.norm(e, axis=1) > tol         # zero-length edges at degenerate vertices
        inside = np.all(side[:, real] > 0, axis=1)
        count += inside
    assert np.all(count == 1), np.bincount(count)


@pytest.mark.parametrize("name", list(MESHES))
def test_voronoi_cells_tile_the_domain(name):
    m = mesh(name)
    check_cells(m)
    # the restricted triangulation covers the domain too
    area = triangle_areas(m.points, m.tri.simplices)
    assert np.all(area > 0)
    assert abs(area.sum() - m.domain.area) <= 1e-12 * m.domain.area


@pytest.mark.parametrize("name", ["contraction", "contraction_square", "contraction_jitter", "l_shape",
                                  "l_shape_square"])
def test_non_convex_visibility(name):
    """Nodes only neighbour nodes they see: every Delaunay edge lies in the domain."""
    m = mesh(name)
    dom = m.domain
    i, j = delaunay_edges(m.tri)
    p, q = m.points[i], m.points[j]
    mid = np.ascontiguousarray(0.5 * (p + q))
    assert np.all(points_in_polygon(mid, dom.vertices))
    v = dom.vertices
    for k in range(len(v)):
        assert not np.any(segments_cross(p, q, v[k], v[(k + 1) % len(v)])), k
    # the cells are cut at the re-entrant corners, and no cell vertex lies outside
    assert np.any(m.cells.label == geo.INTERNAL)
    assert np.all(points_in_polygon(np.ascontiguousarray(np.column_stack([m.cells.x, m.cells.y])), v))
    if dom is CONTRACTION:
        # nodes in the narrow part never neighbour nodes hidden behind the re-entrant corners
        narrow = m.points[:, 0] > 100 + 1e-9
        hidden = (m.points[:, 0] < 100 - 1e-9) & (np.abs(m.points[:, 1]) > 10 + 1e-9)
        for a, b in ((i, j), (j, i)):
            sel = narrow[a] & hidden[b]
            # visible only when the segment passes the corner on the fluid side: check the crossing of x = 100
            pa, pb = m.points[a[sel]], m.points[b[sel]]
            t = (100 - pa[:, 0]) / (pb[:, 0] - pa[:, 0])
            y = pa[:, 1] + t * (pb[:, 1] - pa[:, 1])
            assert np.all(np.abs(y) <= 10 + 1e-12)
        assert len(m.pieces) >= 2


def test_convex_pieces_partition_the_domain():
    for dom in (SQUARE, L_SHAPE, CONTRACTION, TRAPEZOID, TILTED):
        pieces = geo.convex_pieces(dom)
        total = 0.0
        for pts, labels in pieces:
            e = np.roll(pts, -1, axis=0) - pts
            cross = e[:, 0] * np.roll(e[:, 1], -1) - e[:, 1] * np.roll(e[:, 0], -1)
            assert np.all(cross >= -1e-12)
            total += 0.5 * np.sum(pts[:, 0] * np.roll(pts[:, 1], -1) - np.roll(pts[:, 0], -1) * pts[:, 1])
            for k, lab in enumerate(labels):
                if lab != geo.INTERNAL:   # a wall label names the domain edge the piece edge lies on
                    w = -1 - lab
                    assert np.allclose(pts[k], dom.vertices[w]) and \
                        np.allclose(pts[(k + 1) % len(pts)], dom.vertices[(w + 1) % len(dom.vertices)])
        assert total == pytest.approx(dom.area, rel=1e-13)
        assert (len(pieces) == 1) == (dom is not L_SHAPE and dom is not CONTRACTION)


# --------------------------------------------------------------------------- 2. natural-neighbour interpolation
def inward_normals(domain):
    v = domain.vertices
    t = np.roll(v, -1, axis=0) - v
    t /= np.linalg.norm(t, axis=1)[:, None]
    return np.column_stack([-t[:, 1], t[:, 0]])


def wall_points(m: Mesh, rng, n_random=60):
    """Midpoints between consecutive wall nodes and random points on the walls, with their wall index."""
    v = m.domain.vertices
    nv = len(v)
    bnd = m.points[:m.n_boundary]
    mids = 0.5 * (bnd + np.roll(bnd, -1, axis=0))
    pts, wall = [mids], []
    # the wall of each midpoint: the boundary nodes run around the walls in order
    wall.append(np.argmin(wall_distances(m.domain, mids), axis=1))
    k = rng.integers(0, nv, n_random)
    t = rng.uniform(0.0, 1.0, n_random)
    pts.append(v[k] + t[:, None] * (v[(k + 1) % nv] - v[k]))
    wall.append(k)
    return np.concatenate(pts), np.concatenate(wall), mids


def corner_points(m: Mesh):
    """Points just inside every corner, along the bisector of its two walls."""
    v = m.domain.vertices
    nrm = inward_normals(m.domain)
    out = []
    for k in range(len(v)):
        d = nrm[k] + nrm[k - 1]
        d /= np.linalg.norm(d)
        for delta in (1e-9, 1e-5, 1e-2, 0.3):
            out.append(v[k] + delta * m.spacing * d)
    out = np.array(out)
    return np.ascontiguousarray(out[points_in_polygon(np.ascontiguousarray(out), v)])


def interior_points(m: Mesh, rng, n=400):
    lo, hi = m.domain.bounds
    p = rng.uniform(lo, hi, (4 * n, 2))
    p = p[points_in_polygon(np.ascontiguousarray(p), m.domain.vertices)][:n]
    return np.ascontiguousarray(p)


INTERP_MESHES = ["random", "hex", "square", "square_jitter", "collinear_rows", "l_shape", "contraction",
                 "contraction_square4", "trapezoid", "tilted"]
MODES = {"laplace": LAPLACE, "sibson": SIBSON}


@pytest.mark.parametrize("mode", list(MODES))
@pytest.mark.parametrize("name", INTERP_MESHES)
def test_natural_neighbour_weights(name, mode):
    m = mesh(name)
    mode = MODES[mode]
    rng = np.random.default_rng(11)
    on_wall, wall_of, mids = wall_points(m, rng)
    query = np.ascontiguousarray(np.concatenate([interior_points(m, rng), on_wall, corner_points(m), m.points]))
    w = weights(m.tri, query, start_triangles(m.tri, query), mode)
    count = np.diff(w.offsets)
    owner = np.repeat(np.arange(len(query)), count)
    assert np.all(count >= 1)
    # partition of unity, non-negative
    total = np.bincount(owner, weights=w.weight, minlength=len(query))
    assert np.max(np.abs(total - 1.0)) <= 1e-13
    assert np.min(w.weight) >= -1e-13
    # linear precision
    a, b, c = 1.5, -0.8, 0.45
    f = a + b * m.points[:, 0] + c * m.points[:, 1]
    exact = a + b * query[:, 0] + c * query[:, 1]
    scale = np.max(np.abs(f))
    assert np.max(np.abs(w.apply(f) - exact)) <= 1e-12 * scale
    # the coordinates reproduce the point itself (vector form of linear precision)
    assert np.max(np.abs(w.apply(m.points) - query)) <= 1e-12 * np.max(np.abs(m.points))
    # interpolating at the nodes: exactly the nodal value
    values = rng.normal(size=m.tri.n)
    at_nodes = w.apply(values)[-m.tri.n:]
    assert np.array_equal(at_nodes, values)
    # on a wall between two wall nodes: the 1D linear interpolation of those two nodes only
    nw = len(on_wall)
    first = len(query) - m.tri.n - len(corner_points(m)) - nw
    bnd = m.points[:m.n_boundary]
    for q in range(first, first + nw):
        idx = w.index[w.offsets[q]:w.offsets[q + 1]]
        wt = w.weight[w.offsets[q]:w.offsets[q + 1]]
        used = idx[wt > 1e-14]
        assert len(used) <= 2 and np.all(used < m.n_boundary)
        assert np.all(wall_distances(m.domain, m.points[used])[:, wall_of[q - first]] <= 1e-9 * m.spacing)
    # the midpoints between consecutive wall nodes get the mean of the two
    vm = w.apply(values)[first:first + len(mids)]
    assert np.allclose(vm, 0.5 * (values[:m.n_boundary] + np.roll(values[:m.n_boundary], -1)), rtol=0,
                       atol=1e-14 * np.max(np.abs(values)))
    # the compiled direct interpolation agrees with the stored weights
    direct = interpolate_fields(m.tri, query, start_triangles(m.tri, query), np.column_stack([f, values]), mode)
    assert np.allclose(direct, w.apply(np.column_stack([f, values])), rtol=0, atol=1e-13 * scale)
    # natural neighbours are visible from the point (the constrained cavity stops at walls)
    if not m.convex:
        v = m.domain.vertices
        p, qn = query[owner], m.points[w.index]
        sel = w.weight > 0
        for k in range(len(v)):
            assert not np.any(segments_cross(p[sel], qn[sel], v[k], v[(k + 1) % len(v)]))


@pytest.mark.parametrize("mode", list(MODES))
def test_weights_of_a_point_with_many_natural_neighbours(mode):
    """The centre of 20 cocircular nodes has all 20 as natural neighbours, more than the single pass keeps
    per point (interpolation.WIDTH): its weights are still 1/20 each, and the other points' unchanged."""
    from shallowsim.nvm import interpolation
    ring = 20
    assert ring > interpolation.WIDTH
    angle = 2.0 * np.pi * np.arange(ring) / ring
    points = np.concatenate([SQUARE.vertices, 5.0 + 2.0 * np.column_stack([np.cos(angle), np.sin(angle)])])
    tri = geo.triangulate(points, SQUARE, True)
    rng = np.random.default_rng(5)
    others = rng.uniform(0.5, 9.5, (50, 2))
    query = np.ascontiguousarray(np.concatenate([others[:25], [[5.0, 5.0]], others[25:]]))
    w = weights(tri, query, start_triangles(tri, query), MODES[mode])
    centre = slice(w.offsets[25], w.offsets[26])
    assert w.offsets[26] - w.offsets[25] == ring
    assert np.allclose(w.weight[centre], 1.0 / ring, rtol=0, atol=1e-12)
    assert np.array_equal(np.sort(w.index[centre]), np.arange(4, 4 + ring))
    a, b, c = 1.5, -0.8, 0.45
    f = a + b * points[:, 0] + c * points[:, 1]
    assert np.max(np.abs(w.apply(f) - (a + b * query[:, 0] + c * query[:, 1]))) <= 1e-12 * np.max(np.abs(f))
    # the same weights as each point alone (the two-pass path of the centre changed no other point's)
    for q in (0, 40):
        alone = weights(tri, query[q:q + 1], start_triangles(tri, query[q:q + 1]), MODES[mode])
        assert np.array_equal(alone.index, w.index[w.offsets[q]:w.offsets[q + 1]])
        assert np.array_equal(alone.weight, w.weight[w.offsets[q]:w.offsets[q + 1]])


@pytest.mark.parametrize("mode", list(MODES))
@pytest.mark.parametrize("name", ["random", "hex", "square", "contraction", "contraction_square4", "l_shape"])
def test_natural_neighbour_interpolant_is_continuous(name, mode):
    """Nearby points give nearby values where the natural-neighbour set changes (on circumcircles), at
    the degenerate Voronoi vertices of a square lattice, next to nodes, walls and corners."""
    m = mesh(name)
    mode = MODES[mode]
    rng = np.random.default_rng(5)
    values = rng.uniform(-1.0, 1.0, m.tri.n)
    dom, s = m.domain, m.spacing
    eps = 1e-9

    def value(p):
        p = np.ascontiguousarray(p)
        return interpolate_fields(m.tri, p, start_triangles(m.tri, p), values, mode)

    def inside(p, margin):
        p = np.ascontiguousarray(p)
        return points_in_polygon(p, dom.vertices) & (dom.edge_distance(p) > margin)

    bound = 1e-5       # |f(p) - f(p')| for |p - p'| ~ 1e-9 s (a jump would be O(1))
    # across circumcircles of the Delaunay triangles
    t = rng.choice(len(m.tri.simplices), 300)
    theta = rng.uniform(0, 2 * np.pi, len(t))
    r = np.sqrt(m.tri.radius2[t])
    u = np.column_stack([np.cos(theta), np.sin(theta)])
    p_in = m.tri.circumcentre[t] + (r * (1 - eps))[:, None] * u
    p_out = m.tri.circumcentre[t] + (r * (1 + eps))[:, None] * u
    p_on = m.tri.circumcentre[t] + r[:, None] * u
    ok = inside(p_in, 1e-6 * s) & inside(p_out, 1e-6 * s)
    assert ok.sum() > 50
    f_in, f_on, f_out = value(p_in[ok]), value(p_on[ok]), value(p_out[ok])
    assert np.max(np.abs(f_in - f_out)) <= bound
    assert np.max(np.abs(f_in - f_on)) <= bound
    # at the Voronoi vertices (circumcentres; four cocircular nodes on the square lattice)
    cc = m.tri.circumcentre[inside(m.tri.circumcentre, 1e-6 * s)]
    f0 = value(cc)
    for d in ((1, 1), (-1, 1), (-1, -1), (1, -1), (1, 0), (0, 1)):
        assert np.max(np.abs(value(cc + eps * s * np.array(d)) - f0)) <= bound
    # next to the nodes
    for d in ((1, 0), (0.6, 0.8), (-0.8, 0.6)):
        p = m.points + eps * s * np.array(d)
        ok = points_in_polygon(np.ascontiguousarray(p), dom.vertices)
        assert np.max(np.abs(value(p[ok]) - values[ok])) <= bound
    # next to the walls and corners: the limit is the value on the wall / at the corner
    on_wall, wall_of, _ = wall_points(m, rng)
    nrm = inward_normals(dom)
    near = on_wall + eps * s * nrm[wall_of]
    ok = points_in_polygon(np.ascontiguousarray(near), dom.vertices)
    assert np.max(np.abs(value(near[ok]) - value(on_wall[ok]))) <= bound
    v = dom.vertices
    corners = [i for i in range(m.n_boundary) if np.min(np.linalg.norm(v - m.points[i], axis=1)) == 0]
    cp = corner_points(m)
    nearest = np.argmin(np.linalg.norm(cp[:, None] - m.points[None, corners], axis=2), axis=1)
    close = np.linalg.norm(cp - m.points[np.array(corners)[nearest]], axis=1) <= 1e-8 * s
    assert np.max(np.abs(value(cp[close]) - values[np.array(corners)[nearest[close]]])) <= bound


@pytest.mark.parametrize("mode", list(MODES))
@pytest.mark.parametrize("name", ["random", "square", "contraction"])
def test_scatter_is_the_transpose_of_apply(name, mode):
    m = mesh(name)
    rng = np.random.default_rng(3)
    on_wall, _, _ = wall_points(m, rng)
    query = np.ascontiguousarray(np.concatenate([interior_points(m, rng), on_wall, m.points[:20]]))
    w = weights(m.tri, query, start_triangles(m.tri, query), MODES[mode])
    a = rng.normal(size=(m.tri.n, 2))
    b = rng.normal(size=(len(query), 2))
    lhs = np.sum(w.apply(a) * b)
    rhs = np.sum(a * w.scatter(b))
    assert abs(lhs - rhs) <= 1e-12 * np.sum(np.abs(b)) * np.max(np.abs(a))
    # 1D fields too, and against the dense matrix
    dense = np.zeros((len(query), m.tri.n))
    np.add.at(dense, (np.repeat(np.arange(len(query)), np.diff(w.offsets)), w.index), w.weight)
    assert np.allclose(w.scatter(b[:, 0]), dense.T @ b[:, 0], rtol=0, atol=1e-12)
    assert np.allclose(w.apply(a[:, 1]), dense @ a[:, 1], rtol=0, atol=1e-12)
    assert w.scatter(b[:, 0]).shape == (m.tri.n,)
    # scattering ones: each point hands out exactly 1 (partition of unity)
    assert w.scatter(np.ones(len(query))).sum() == pytest.approx(len(query), rel=1e-13)


# --------------------------------------------------------------------------- 3. the Green-theorem gradient
RECT_10x8 = {"rectangle": {"x": [0, 10], "y": [0, 8]}}
GRADIENT_CASES = {
    "hex": (RECT_10x8, 0.7, "hex", 0.0),
    "hex_jitter": (RECT_10x8, 0.7, "hex", 0.2),
    "square": (RECT_10x8, 0.5, "square", 0.0),
    "square_jitter": (RECT_10x8, 0.5, "square", 0.3),
    "polar": (RECT_10x8, 0.6, "polar", 0.0),
    "trapezoid": ({"polygon": TRAPEZOID.vertices.tolist()}, 0.5, "hex", 0.1),
    "trapezoid_square": ({"polygon": TRAPEZOID.vertices.tolist()}, 0.5, "square", 0.0),
    "l_shape": ({"polygon": L_SHAPE.vertices.tolist()}, 0.6, "hex", 0.1),
    "contraction": ({"polygon": CONTRACTION.vertices.tolist()}, 4.0, "hex", 0.0),
    "contraction_square": ({"polygon": CONTRACTION.vertices.tolist()}, 4.0, "square", 0.0),
}


def prepared(domain, spacing, layout, jitter, interpolation="laplace"):
    case = parse_case({"name": "g", "method": "nvm", "time": {"end": 1.0}, "domain": domain,
                       "particles": {"spacing": spacing, "layout": layout},
                       "nvm": {"jitter": jitter, "interpolation": interpolation}, "initial": {"depth": 1.0}})
    return simulation.prepare(case)


@pytest.mark.parametrize("interpolation", ["laplace", "sibson"])
@pytest.mark.parametrize("name", list(GRADIENT_CASES))
def test_gradient_exact_for_linear_fields(name, interpolation):
    prep = prepared(*GRADIENT_CASES[name], interpolation=interpolation)
    x = prep.state.position
    boundary = prep.state.boundary.astype(bool)
    assert boundary.sum() > 10 and (~boundary).sum() > 10
    for a, b, c in ((2.0, 0.7, -1.3), (-5.0, 0.0, 3.0), (0.3, -2.5, 0.0)):
        f = a + b * x[:, 0] + c * x[:, 1]
        grad = prep.method.gradient(f)
        assert grad.shape == (len(x), 2)
        err = np.max(np.abs(grad - np.array([b, c])), axis=1)
        assert np.max(err) <= 1e-10 * math.hypot(b, c), (np.argmax(err), x[np.argmax(err)], np.max(err))
    # the C-property: a constant has no gradient, at every node
    for a in (1.0, 37.5):
        grad = prep.method.gradient(np.full(len(x), a))
        assert np.max(np.abs(grad)) <= 1e-12 * a


# --------------------------------------------------------------------------- 4. flip repair of the triangulation
FLIP_MESHES = ["hex", "square", "square_jitter", "random", "trapezoid", "l_shape", "contraction"]


def displaced(m: Mesh, amplitude, seed):
    """Interior nodes moved by up to `amplitude` spacings in random directions; wall nodes stay."""
    rng = np.random.default_rng(seed)
    pts = m.points.copy()
    n_in = len(pts) - m.n_boundary
    r = amplitude * m.spacing * np.sqrt(rng.uniform(0, 1, n_in))
    # random nodes may sit by a wall or by each other: no node crosses half the height of its triangles,
    # so none inverts and the repair must succeed by flips
    simp = m.tri.simplices
    area2 = 2 * triangle_areas(m.points, simp)
    height = np.full(len(pts), np.inf)
    for k in range(3):
        opposite = np.linalg.norm(m.points[simp[:, (k + 1) % 3]] - m.points[simp[:, (k + 2) % 3]], axis=1)
        np.minimum.at(height, simp[:, k], area2 / opposite)
    r = np.minimum(r, np.minimum(0.4 * m.domain.edge_distance(pts[m.n_boundary:]), 0.45 * height[m.n_boundary:]))
    th = rng.uniform(0, 2 * np.pi, n_in)
    pts[m.n_boundary:] += r[:, None] * np.column_stack([np.cos(th), np.sin(th)])
    assert np.all(points_in_polygon(pts, m.domain.vertices))
    return np.ascontiguousarray(pts)


def edge_set(simplices):
    e = np.sort(np.concatenate([simplices[:, [0, 1]], simplices[:, [1, 2]], simplices[:, [2, 0]]]), axis=1)
    return set(map(tuple, e.tolist()))


@pytest.mark.parametrize("name", FLIP_MESHES)
def test_flip_repair_gives_the_delaunay_triangulation(name):
    m = mesh(name)
    assert_valid_triangulation(m.tri, m.domain)
    tri = m.tri
    pts = m.points
    flipped_any = False
    for step, seed in enumerate((1, 2, 3)):
        pts = displaced(m, 0.24, seed) if step == 0 else \
            np.ascontiguousarray(pts + 0.3 * (displaced(m, 0.24, seed) - m.points))
        new, rebuilt = geo.update(tri, pts, m.domain, m.convex)
        assert not rebuilt                                  # repaired by flips, no Qhull
        assert new.points is not tri.points and np.array_equal(new.points, pts)
        assert_valid_triangulation(new, m.domain)
        flipped_any |= edge_set(new.simplices) != edge_set(tri.simplices)
        # the same Voronoi cells as a triangulation from scratch
        fresh = geo.triangulate(pts, m.domain, m.convex)
        a_new = geo.voronoi_cells(new, m.packed, m.spacing).area
        a_fresh = geo.voronoi_cells(fresh, m.packed, m.spacing).area
        assert np.max(np.abs(a_new - a_fresh)) <= 1e-10 * m.spacing ** 2
        assert abs(a_new.sum() - m.domain.area) <= 1e-12 * m.domain.area
        tri = new
    assert flipped_any
    check_cells(Mesh(m.domain, m.spacing, pts, m.n_boundary, m.pieces, m.packed, m.convex, tri,
                     geo.voronoi_cells(tri, m.packed, m.spacing)))


def assert_same_as_qhull(tri, domain, convex):
    """Qhull's Delaunay triangulation of the same nodes, up to the diagonals of cocircular quadrilaterals."""
    fresh = geo.triangulate(tri.points, domain, convex)
    ours, theirs = edge_set(tri.simplices), edge_set(fresh.simplices)
    if ours == theirs:
        return
    # a differing edge is a tie: the four nodes of its quadrilateral lie on one circle
    pts = tri.points
    for simp, nbr in ((tri.simplices, tri.neighbors), (fresh.simplices, fresh.neighbors)):
        for t, k in zip(*np.nonzero(nbr >= 0)):
            b, c = simp[t, (k + 1) % 3], simp[t, (k + 2) % 3]
            if (min(b, c), max(b, c)) in ours & theirs:
                continue
            d = simp[nbr[t, k]].sum() - b - c
            centre, r2 = geo.circumcircles(pts, simp[t:t + 1])
            assert abs(np.sum((pts[d] - centre[0]) ** 2) - r2[0]) <= 1e-9 * r2[0], (b, c)


def empty_circumcircles(tri, rtol=1e-9):
    """No node strictly inside any triangle's circumcircle (the Delaunay property, checked globally)."""
    tree = cKDTree(tri.points)
    for t, (centre, r2) in enumerate(zip(tri.circumcentre, tri.radius2)):
        inside = set(tree.query_ball_point(centre, np.sqrt(r2) * (1 - rtol))) - set(tri.simplices[t].tolist())
        assert not inside, (t, inside)


def moved_far(m: Mesh, amplitude, seed):
    """Every node moved by up to `amplitude` spacings: interior nodes anywhere inside the domain, wall nodes
    along their wall (far enough to pass their neighbours), corners fixed. Many triangles invert."""
    rng = np.random.default_rng(seed)
    pts = m.points.copy()
    _, edge, corner = seeding.boundary_nodes(m.domain, m.spacing)
    v = m.domain.vertices
    for i in np.nonzero(~corner)[0]:
        a, b = v[edge[i]], v[(edge[i] + 1) % len(v)]
        e2 = np.sum((b - a) ** 2)
        t = (pts[i] - a) @ (b - a) / e2 + rng.uniform(-amplitude, amplitude) * m.spacing / np.sqrt(e2)
        pts[i] = a + np.clip(t, 1e-3, 1 - 1e-3) * (b - a)
    inner = pts[m.n_boundary:]
    step = amplitude * m.spacing * rng.uniform(-1, 1, inner.shape)
    for _ in range(40):     # halve the moves that leave the domain (or land on a wall)
        out = ~points_in_polygon(np.ascontiguousarray(inner + step), v) | \
            (m.domain.edge_distance(inner + step) < 1e-3 * m.spacing)
        if not out.any():
            break
        step[out] *= 0.5
    step[out] = 0.0
    pts[m.n_boundary:] = inner + step
    return np.ascontiguousarray(pts)


KINETIC_MESHES = ["hex", "random", "square", "square_jitter", "trapezoid", "tilted", "collinear_rows", "l_shape",
                  "contraction"]


@pytest.mark.parametrize("name", KINETIC_MESHES)
def test_kinetic_repair_through_inverted_triangles(name):
    """Nodes moving up to 1.5 spacings in one step (hundreds of triangles would invert, wall nodes pass each
    other): the repair keeps the triangulation valid on the way and ends at Qhull's Delaunay triangulation
    (up to cocircular ties) without rebuilding it, also across the re-entrant corners of non-convex domains."""
    m = mesh(name)
    inverted = 0
    for seed, amplitude in ((1, 0.3), (2, 0.8), (3, 1.5), (4, 1.5)):
        pts = moved_far(m, amplitude, seed)
        inverted += int(np.sum(triangle_areas(pts, m.tri.hull_simplices) <= 0))
        new, rebuilt = geo.update(m.tri, pts, m.domain, m.convex)
        assert not rebuilt
        assert_same_as_qhull(new, m.domain, m.convex)
        # the whole triangulation of the hull: valid, covering it, Delaunay
        whole = geo.restricted_triangulation(new.points, new.hull_simplices, new.hull_neighbors, m.domain, True)
        area = triangle_areas(whole.points, whole.simplices)
        assert np.all(area > 0)
        assert abs(area.sum() - ConvexHull(pts).volume) <= 1e-12 * m.domain.area
        empty_circumcircles(whole)
        if m.convex:   # (restricted to a non-convex domain, nodes this close to walls can leave gaps, as Qhull's)
            assert_valid_triangulation(new, m.domain)
    assert inverted > 50


def test_kinetic_repair_over_a_run_of_steps():
    """Repaired step after step from its own previous result (never from Qhull's), the triangulation
    stays Qhull's Delaunay triangulation."""
    m = mesh("random")
    tri = m.tri
    for seed in range(12):
        pts = moved_far(Mesh(m.domain, m.spacing, tri.points, m.n_boundary, m.pieces, m.packed, m.convex, tri,
                             m.cells), 0.6, 10 + seed)
        tri, rebuilt = geo.update(tri, pts, m.domain, m.convex)
        assert not rebuilt
        assert_valid_triangulation(tri, m.domain)
        assert_same_as_qhull(tri, m.domain, m.convex)


def scipy_edges_up_to_ties(points, ours_simp, ours_nbr):
    """Compare our triangulation with scipy.spatial.Delaunay of the same points (its default options; its
    flat slivers along straight walls dropped): every edge in one only must be the diagonal of a
    cocircular quadrilateral, a tie either choice satisfies. Returns how many edges differ."""
    ref = Delaunay(points)
    keep = np.abs(triangle_areas(points, ref.simplices)) > 1e-12 * np.ptp(points, axis=0).max() ** 2
    ours, theirs = edge_set(ours_simp), edge_set(ref.simplices[keep])
    differing = ours ^ theirs
    for simp, nbr, only in ((ours_simp, ours_nbr, ours - theirs), (ref.simplices, ref.neighbors, theirs - ours)):
        for t, k in zip(*np.nonzero(nbr >= 0)):
            b, c = simp[t, (k + 1) % 3], simp[t, (k + 2) % 3]
            if (min(b, c), max(b, c)) not in only:
                continue
            d = simp[nbr[t, k]].sum() - b - c
            a = simp[t, k]
            centre, r2 = circumcircle(points[a], points[b], points[c])
            assert abs(np.sum((points[d] - centre) ** 2) - r2) <= 1e-8 * r2, (b, c)
    return len(differing)


def circumcircle(a, b, c):
    bx, by, cx, cy = b[0] - a[0], b[1] - a[1], c[0] - a[0], c[1] - a[1]
    d = 2.0 * (bx * cy - by * cx)
    ux = (cy * (bx * bx + by * by) - by * (cx * cx + cy * cy)) / d
    uy = (bx * (cx * cx + cy * cy) - cx * (bx * bx + by * by)) / d
    return a + np.array([ux, uy]), ux * ux + uy * uy


@pytest.mark.parametrize("name", ["random", "hex", "square_jitter", "trapezoid"])
def test_repair_after_random_motions_equals_scipy_delaunay(name):
    """Step after step of random motions (up to a spacing, repaired from the previous repair, never from
    Qhull): the triangulation has scipy.spatial.Delaunay's edges, up to cocircular ties, and no rebuild."""
    m = mesh(name)
    assert m.convex
    tri = m.tri
    ties = 0
    for seed in range(8):
        pts = moved_far(Mesh(m.domain, m.spacing, tri.points, m.n_boundary, m.pieces, m.packed, m.convex, tri,
                             m.cells), 0.2 + 0.1 * seed, 100 + seed)
        tri, rebuilt = geo.update(tri, pts, m.domain, m.convex)
        assert not rebuilt
        assert np.array_equal(tri.points, pts)
        ties += scipy_edges_up_to_ties(pts, tri.simplices, tri.neighbors)
    assert ties <= 0.02 * 8 * len(edge_set(tri.simplices))


def test_a_node_crossing_the_hull_falls_back_to_qhull():
    """A node leaving the nodes' convex hull (possible where the nodes do not reach the walls: a wet edge)
    is no flip: Qhull rebuilds."""
    m = mesh("hex")
    pts = m.points.copy()
    interior = np.arange(m.n_boundary, m.tri.n)
    i = interior[np.argmin(pts[interior, 1])]            # the interior node nearest the wall y = 0
    pts[i, 1] = -0.5 * m.spacing
    new, rebuilt = geo.update(m.tri, np.ascontiguousarray(pts), m.domain, m.convex)
    assert rebuilt
    assert edge_set(new.simplices) == edge_set(geo.triangulate(pts, m.domain, m.convex).simplices)


@pytest.mark.parametrize("name", ["random", "hex", "square", "collinear_rows", "contraction", "l_shape"])
def test_nodes_dropped_and_added_without_qhull(name):
    """Open edges drop nodes and add rows, adaptivity merges and splits: the triangulation is changed in place
    (a dropped node's hole re-triangulated, on the hull too; a new node joined to the hull edges it sees,
    splitting the triangle it falls in, or the two beside an edge it lies on) and equals Qhull's."""
    m = mesh(name)
    for seed in range(4):
        rng = np.random.default_rng(seed)
        keep = np.ones(m.tri.n, dtype=bool)
        keep[rng.choice(m.n_boundary, 3, replace=False)] = False            # wall nodes (on the hull too)
        keep[rng.choice(np.arange(m.n_boundary, m.tri.n), 3, replace=False)] = False
        lo, hi = m.points.min(axis=0), m.points.max(axis=0)
        simp = m.tri.hull_simplices
        t, k = rng.integers(len(simp), size=2), rng.integers(3, size=2)
        on_edges = 0.5 * (m.points[simp[t, (k + 1) % 3]] + m.points[simp[t, (k + 2) % 3]])
        ends = np.concatenate([simp[t, (k + 1) % 3], simp[t, (k + 2) % 3]])
        keep[ends] = True                                                   # (the edges' ends stay)
        added = np.concatenate([lo + rng.uniform(-0.3, 1.3, (3, 2)) * (hi - lo),   # mostly outside the hull
                                lo + rng.uniform(0.1, 0.9, (3, 2)) * (hi - lo), on_edges])
        new, rebuilt = geo.change_nodes(m.tri, keep, added, m.domain, m.convex)
        assert not rebuilt
        pts = np.concatenate([m.points[keep], added])
        assert np.array_equal(new.points, pts)
        assert_same_as_qhull(new, m.domain, m.convex)
        whole = geo.restricted_triangulation(new.points, new.hull_simplices, new.hull_neighbors, m.domain, True)
        area = triangle_areas(whole.points, whole.simplices)
        assert np.all(area > 0)
        assert abs(area.sum() - ConvexHull(pts).volume) <= 1e-12 * ConvexHull(pts).volume
        empty_circumcircles(whole)


@pytest.mark.parametrize("name", ["hex", "random", "contraction"])
def test_inverted_triangle_is_flipped_away(name):
    """A node pushed across the opposite edge of one of its triangles: repaired by flips, no Qhull."""
    m = mesh(name)
    pts = m.points.copy()
    centre = 0.5 * np.sum(m.domain.bounds, axis=0)
    interior = np.arange(m.n_boundary, m.tri.n)
    i = interior[np.argmin(np.linalg.norm(pts[interior] - centre, axis=1))]
    t = m.tri.node_tri[i]
    k = int(np.nonzero(m.tri.simplices[t] == i)[0][0])
    b, c = m.tri.simplices[t, (k + 1) % 3], m.tri.simplices[t, (k + 2) % 3]
    foot = 0.5 * (pts[b] + pts[c])
    pts[i] = foot + 0.3 * (foot - pts[i])
    assert points_in_polygon(pts[i:i + 1], m.domain.vertices)[0]
    assert triangle_areas(pts, m.tri.simplices[t:t + 1])[0] < 0
    new, rebuilt = geo.update(m.tri, np.ascontiguousarray(pts), m.domain, m.convex)
    assert not rebuilt
    assert_valid_triangulation(new, m.domain)
    assert_same_as_qhull(new, m.domain, m.convex)
    check_cells(Mesh(m.domain, m.spacing, pts, m.n_boundary, m.pieces, m.packed, m.convex, new,
                     geo.voronoi_cells(new, m.packed, m.spacing)))


# --------------------------------------------------------------------------- 5. mass cells
MASS_MESHES = ["hex", "square", "random", "trapezoid", "l_shape", "contraction", "contraction_square4"]


def mass_cells(m: Mesh) -> MassCells:
    return MassCells.from_voronoi(m.cells, m.domain.vertices, m.spacing)


def expected_kinds(m: Mesh, vertices):
    tol = 1e-9 * m.spacing
    d = wall_distances(m.domain, vertices)
    kind = np.where(np.min(d, axis=1) <= tol, np.argmin(d, axis=1), INTERIOR)
    at_corner = np.min(np.linalg.norm(vertices[:, None] - m.domain.vertices[None], axis=2), axis=1) <= tol
    kind[at_corner] = CORNER
    return kind


def mass_polygons(mc: MassCells):
    for p in range(len(mc.poly_owner)):
        yield int(mc.poly_owner[p]), mc.vert_index[mc.poly_vert[p]:mc.poly_vert[p + 1]]


def count_cover(mc: MassCells, sample):
    count = np.zeros(len(sample), dtype=int)
    for _, ids in mass_polygons(mc):
        count += points_in_polygon(sample, np.ascontiguousarray(mc.vertices[ids]))
    return count


def domain_sample(m: Mesh, n=2000, seed=9):
    lo, hi = m.domain.bounds
    p = np.random.default_rng(seed).uniform(lo, hi, (n, 2))
    return np.ascontiguousarray(p[points_in_polygon(p, m.domain.vertices)])


def smooth_field(x, m: Mesh, amplitude, seed):
    """A smooth random vector field of size ~`amplitude` spacings and gradient ~`amplitude`."""
    rng = np.random.default_rng(seed)
    x = x / (1.5 * m.spacing)
    out = np.zeros_like(x)
    for _ in range(3):
        k = rng.normal(size=2)
        k /= np.linalg.norm(k)
        phase = rng.uniform(0, 2 * np.pi, 2)
        out[:, 0] += np.sin(x @ k + phase[0])
        out[:, 1] += np.cos(x @ k[::-1] + phase[1])
    return amplitude * m.spacing / 3 * out


def vertex_displacement(mc: MassCells, m: Mesh, amplitude, seed):
    """As in the solver: a smooth node displacement (wall nodes along their wall, corners fixed) carried to
    the vertices by natural-neighbour interpolation. Independent random vertex moves would fold the
    near-degenerate cells, and a raw field would push vertices lying close to a wall across it."""
    disp = smooth_field(m.points, m, amplitude, seed)
    _, edge, corner = seeding.boundary_nodes(m.domain, m.spacing)
    v = m.domain.vertices
    t = v[(edge + 1) % len(v)] - v[edge]
    t /= np.linalg.norm(t, axis=1)[:, None]
    disp[:m.n_boundary] = np.sum(disp[:m.n_boundary] * t, axis=1)[:, None] * t
    disp[:m.n_boundary][corner] = 0.0
    w = weights(m.tri, mc.vertices, np.ascontiguousarray(np.maximum(m.tri.node_tri[mc.hint_node], 0)), LAPLACE)
    return w.apply(disp)


@pytest.mark.parametrize("name", MASS_MESHES)
def test_mass_cells_from_voronoi(name):
    m = mesh(name)
    mc = mass_cells(m)
    n = m.tri.n
    assert np.max(np.abs(mc.node_areas(n) - m.cells.area)) <= 1e-12 * m.spacing ** 2
    assert np.array_equal(mc.reference_area, mc.polygon_areas())
    assert np.all(mc.polygon_areas() > 0)
    assert abs(mc.polygon_areas().sum() - m.domain.area) <= 1e-12 * m.domain.area
    # vertex kinds: the wall a vertex lies on, CORNER at the domain's corners, INTERIOR elsewhere
    assert np.array_equal(mc.kind, expected_kinds(m, mc.vertices))
    for c in m.domain.vertices:   # each corner is one vertex
        assert np.sum(np.linalg.norm(mc.vertices - c, axis=1) <= 1e-9 * m.spacing) == 1
    # coincident vertices are merged: no two vertices closer than the merge tolerance
    d, _ = cKDTree(mc.vertices).query(mc.vertices, 2)
    assert np.min(d[:, 1]) > 1e-9 * m.spacing
    # shared vertices, no T-junctions: every edge is used once each way, except along the walls
    directed = {}
    for owner, ids in mass_polygons(mc):
        assert len(ids) >= 3 and len(set(ids.tolist())) == len(ids)
        for a, b in zip(ids, np.roll(ids, -1)):
            assert (a, b) not in directed
            directed[(a, b)] = owner
    for (a, b), owner in directed.items():
        if (b, a) in directed:
            continue
        ka, kb = mc.kind[a], mc.kind[b]
        walls = {int(k) for k in (ka, kb) if k >= 0}
        assert len(walls) <= 1, (a, b)
        # both ends on one wall: check the segment's midpoint is on the wall too
        mid = 0.5 * (mc.vertices[a] + mc.vertices[b])
        assert np.min(wall_distances(m.domain, mid[None])) <= 1e-9 * m.spacing, (a, b)
    # the hint node owns a polygon using the vertex
    owners = {}
    for owner, ids in mass_polygons(mc):
        for v in ids:
            owners.setdefault(int(v), set()).add(owner)
    assert all(int(mc.hint_node[v]) in owners[v] for v in range(len(mc.vertices)))
    assert mc.distorted() == 0


@pytest.mark.parametrize("name", MASS_MESHES)
def test_mass_cells_move(name):
    m = mesh(name)
    dom, s = m.domain, m.spacing
    scale = float(np.max(np.abs(dom.vertices)))
    mc = mass_cells(m)
    v0 = mc.vertices.copy()
    a0 = mc.polygon_areas()
    on_wall = mc.kind >= 0
    corner = mc.kind == CORNER
    interior = mc.kind == INTERIOR
    assert on_wall.any() and corner.sum() == len(dom.vertices) and interior.any()
    # zero displacement: interior vertices and corners stay exactly; wall vertices are projected back onto
    # their wall, which may change them by round-off only
    mc.move(np.zeros_like(v0), dom.vertices)
    assert np.array_equal(mc.vertices[~on_wall], v0[~on_wall])
    assert np.max(np.abs(mc.vertices - v0)) <= 1e-15 * scale
    assert np.allclose(mc.polygon_areas(), a0, rtol=1e-13, atol=0)
    # a displacement along the walls: wall vertices slide by exactly that, and stay on their wall
    vert = dom.vertices
    tangent = vert[(np.maximum(mc.kind, 0) + 1) % len(vert)] - vert[np.maximum(mc.kind, 0)]
    tangent /= np.linalg.norm(tangent, axis=1)[:, None]
    amount = np.random.default_rng(4).uniform(-0.05, 0.05, len(v0)) * s
    disp = np.where(on_wall[:, None], amount[:, None] * tangent, 0.0)
    mc.move(disp, vert)
    assert np.max(np.abs(mc.vertices - (v0 + disp))) <= 1e-12 * scale
    wd = wall_distances(dom, mc.vertices)
    assert np.all(wd[np.nonzero(on_wall)[0], mc.kind[on_wall]] <= 1e-12 * scale)
    assert abs(mc.polygon_areas().sum() - dom.area) <= 1e-12 * dom.area
    # a normal displacement at the walls is removed; corners never move
    mc = mass_cells(m)
    normal = inward_normals(dom)[np.maximum(mc.kind, 0)]
    mc.move(np.where((on_wall | corner)[:, None], 0.1 * s * normal, 0.0), vert)
    assert np.max(np.abs(mc.vertices - v0)) <= 1e-12 * scale
    # any small displacement field: walls slide, corners stay, interior vertices move by it, and the
    # cells keep tiling the domain
    for seed in (1, 2):
        mc = mass_cells(m)
        disp = vertex_displacement(mc, m, 0.1, seed)
        # plus a raw normal component at the walls, which the walls remove
        disp[on_wall | corner] += smooth_field(v0[on_wall | corner], m, 0.1, seed + 10)
        mc.move(disp, vert)
        assert np.array_equal(mc.vertices[corner], v0[corner])
        assert np.allclose(mc.vertices[interior], v0[interior] + disp[interior], rtol=0, atol=1e-14 * scale)
        wd = wall_distances(dom, mc.vertices)
        assert np.all(wd[np.nonzero(on_wall)[0], mc.kind[on_wall]] <= 1e-12 * scale)
        area = mc.polygon_areas()
        assert abs(area.sum() - dom.area) <= 1e-12 * dom.area
        assert abs(mc.node_areas(m.tri.n).sum() - dom.area) <= 1e-12 * dom.area
        assert mc.distorted() == 0
        assert np.all(count_cover(mc, domain_sample(m)) == 1)
    # an affine map of the interior vertices scales the cells made of interior vertices only by det A
    A = np.array([[1.02, 0.015], [-0.01, 0.985]])
    b = np.array([0.01, -0.02]) * s
    centre = 0.5 * np.sum(dom.bounds, axis=0)
    mc = mass_cells(m)
    disp = np.where(interior[:, None], (v0 - centre) @ (A - np.eye(2)).T + b, 0.0) * (0.2 * s / scale)
    A_eff = np.eye(2) + (A - np.eye(2)) * (0.2 * s / scale)
    mc.move(disp, vert)
    inner = np.array([np.all(interior[ids]) for _, ids in mass_polygons(mc)])
    assert inner.sum() > 10
    area = mc.polygon_areas()
    assert np.allclose(area[inner], np.linalg.det(A_eff) * a0[inner], rtol=1e-11, atol=0)
    assert abs(area.sum() - dom.area) <= 1e-12 * dom.area


@pytest.mark.parametrize("name", ["hex", "square", "contraction"])
def test_mass_cells_distorted(name):
    m = mesh(name)
    mc = mass_cells(m)
    assert mc.distorted() == 0
    # mirror one interior polygon about its centroid: it turns clockwise (inverted)
    interior = mc.kind == INTERIOR
    polys = list(mass_polygons(mc))
    centre = 0.5 * np.sum(m.domain.bounds, axis=0)
    inner = [p for p, (_, ids) in enumerate(polys) if np.all(interior[ids])]
    p = min(inner, key=lambda q: np.linalg.norm(mc.vertices[polys[q][1]].mean(axis=0) - centre))
    ids = polys[p][1]
    c = mc.vertices[ids].mean(axis=0)
    disp = np.zeros_like(mc.vertices)
    disp[ids, 0] = 2 * (c[0] - mc.vertices[ids, 0])
    mc.move(disp, m.domain.vertices)
    assert mc.polygon_areas()[p] < 0
    assert mc.distorted() >= 1
    # collapsing one cell to under 5 % of its area counts too, and so does a self-intersecting one
    mc = mass_cells(m)
    disp = np.zeros_like(mc.vertices)
    disp[ids] = 0.98 * (c - mc.vertices[ids])
    mc.move(disp, m.domain.vertices)
    assert 0 < mc.polygon_areas()[p] < 0.05 * mc.reference_area[p]
    assert mc.distorted() >= 1
    mc = mass_cells(m)
    disp = np.zeros_like(mc.vertices)
    a, b = ids[0], ids[1]
    disp[a], disp[b] = mc.vertices[b] - mc.vertices[a], mc.vertices[a] - mc.vertices[b]   # swap two vertices
    mc.move(disp, m.domain.vertices)
    assert mc.distorted() >= 1


@pytest.mark.parametrize("name", MASS_MESHES)
def test_remap_volumes(name):
    m = mesh(name)
    n = m.tri.n
    rng = np.random.default_rng(21)
    depth = rng.uniform(1.0, 2.0, n)
    # cells that did not move: everyone keeps its volume
    mc = mass_cells(m)
    volume = depth * mc.node_areas(n)
    new = remap_volumes(mc, volume, m.cells)
    assert np.max(np.abs(new - volume) / volume) <= 1e-9
    # distorted but tiling mass cells: total conserved, each node roughly its own volume back
    mc.move(vertex_displacement(mc, m, 0.05, 3), m.domain.vertices)
    volume = depth * mc.node_areas(n)
    new = remap_volumes(mc, volume, m.cells)
    assert abs(new.sum() - volume.sum()) <= 1e-12 * volume.sum()
    assert np.all(new > 0)
    assert np.max(np.abs(new - volume) / volume) <= 0.25
    assert np.median(np.abs(new - volume) / volume) <= 0.05
    # a uniform depth stays uniform: the overlay hands over exactly the overlapped areas
    new = remap_volumes(mc, 1.5 * mc.node_areas(n), m.cells)
    assert np.allclose(new, 1.5 * m.cells.area, rtol=1e-10, atol=0)


def moved_mass_cells(name):
    """As in the solver: the nodes move, the mass-cell vertices follow by interpolation. Returns the mesh,
    the moved mass cells and the Voronoi cells of the moved nodes."""
    m = mesh(name)
    mc = mass_cells(m)
    w = weights(m.tri, mc.vertices, np.ascontiguousarray(np.maximum(m.tri.node_tri[mc.hint_node], 0)), LAPLACE)
    pts = displaced(m, 0.2, 8)
    mc.move(w.apply(pts - m.points), m.domain.vertices)
    tri, _ = geo.update(m.tri, pts, m.domain, m.convex)
    return m, mc, geo.voronoi_cells(tri, m.packed, m.spacing)


@pytest.mark.parametrize("name", ["hex", "random", "contraction"])
def test_remap_after_the_nodes_moved(name):
    """As in the solver: the nodes move, the mass-cell vertices follow by interpolation, the volumes go
    onto the new Voronoi cells."""
    m, mc, cells = moved_mass_cells(name)
    n = m.tri.n
    assert abs(mc.polygon_areas().sum() - m.domain.area) <= 1e-12 * m.domain.area
    volume = np.random.default_rng(2).uniform(1.0, 2.0, n) * mc.node_areas(n)
    new = remap_volumes(mc, volume, cells)
    assert abs(new.sum() - volume.sum()) <= 1e-12 * volume.sum()
    assert np.all(new > 0)
    new = remap_volumes(mc, 0.8 * mc.node_areas(n), cells)
    assert np.allclose(new, 0.8 * cells.area, rtol=1e-10, atol=0)
    # with an inverted cell the total is still conserved (its owner keeps what it cannot hand on)
    polys = list(mass_polygons(mc))
    ids = polys[len(polys) // 2][1]
    c = mc.vertices[ids].mean(axis=0)
    disp = np.zeros_like(mc.vertices)
    disp[ids, 0] = 2 * (c[0] - mc.vertices[ids, 0]) * (mc.kind[ids] == INTERIOR)
    mc.move(disp, m.domain.vertices)
    assert mc.distorted() >= 1
    new = remap_volumes(mc, volume, cells)
    assert abs(new.sum() - volume.sum()) <= 1e-12 * volume.sum()


@pytest.mark.parametrize("name", ["hex", "random", "trapezoid"])
def test_remap_with_a_gradient_is_exact_for_a_linear_depth(name):
    """With the depth gradient the overlay takes a linear depth in each old cell (about its centroid):
    a linear depth is handed on exactly; without it, only to first order. (Convex domains: where a
    moved cell pokes out of a non-convex domain, its whole volume goes to the part inside.)"""
    m, mc, cells = moved_mass_cells(name)
    n = m.tri.n
    slope = np.array([0.3, -0.2]) / m.domain.bounds[1].max()

    def integral(poly_vert, x, y):   # of the depth 2 + slope . x over each polygon: area h(centroid)
        out = []
        for p in range(len(poly_vert) - 1):
            px, py = x[poly_vert[p]:poly_vert[p + 1]], y[poly_vert[p]:poly_vert[p + 1]]
            cross = px * np.roll(py, -1) - np.roll(px, -1) * py
            area = 0.5 * cross.sum()
            cx = np.sum((px + np.roll(px, -1)) * cross) / (6 * area)
            cy = np.sum((py + np.roll(py, -1)) * cross) / (6 * area)
            out.append(area * (2.0 + slope @ [cx, cy]))
        return np.array(out)

    corners = mc.vertices[mc.vert_index]
    volume = np.bincount(mc.poly_owner, integral(mc.poly_vert, corners[:, 0], corners[:, 1]), minlength=n)
    exact = np.bincount(cells.poly_owner, integral(cells.poly_vert, cells.x, cells.y), minlength=n)
    second = remap_volumes(mc, volume, cells, np.tile(slope, (n, 1)))
    first = remap_volumes(mc, volume, cells)
    assert abs(second.sum() - volume.sum()) <= 1e-12 * volume.sum()
    assert np.max(np.abs(second - exact) / exact) <= 1e-9
    assert np.max(np.abs(first - exact) / exact) >= 1e-5



@pytest.mark.parametrize("name", sorted(MESHES))
def test_circumcentre_walk_gives_the_clipped_cells(name):
    """The cells found by walking each interior node's triangles (their circumcentres) are the clipped
    ones: the same area to round-off, and the same neighbour across every edge longer than 1e-9 spacings
    (a square lattice's cocircular nodes give zero-length edges, which either form may list); cells at
    the walls, and all of them in non-convex domains, are clipped by both."""
    m = mesh(name)
    walked = geo.voronoi_cells(m.tri, m.packed, m.spacing)
    clipped = geo.voronoi_cells(m.tri, m.packed, m.spacing, walk=False)
    np.testing.assert_allclose(walked.area, clipped.area, rtol=1e-9, atol=1e-12 * m.spacing ** 2)
    assert np.array_equal(np.diff(walked.poly_start), np.diff(clipped.poly_start))

    def across(cells, node):
        out = set()
        for pts, labels in cells.polygons(node):
            length = np.linalg.norm(np.roll(pts, -1, axis=0) - pts, axis=1)
            out |= {int(lab) for lab, d in zip(labels, length) if d > 1e-9 * m.spacing}
        return out

    assert all(across(walked, i) == across(clipped, i) for i in range(m.tri.n))

    xy, _, nv = m.packed
    if len(nv) == 1 and name != "collinear_walls":   # convex, with interior nodes: the comparison above
        # was not between two clips (a third of the nodes of the thin channel, most of the others)
        scratch = np.empty((2, geo.CELL_SLOTS))
        labels = np.empty(geo.CELL_SLOTS, dtype=np.int64)
        inside = geo.inside_convex(m.tri.circumcentre, xy, nv[0], 1e-6 * m.spacing)
        walked_nodes = sum(geo.circumcentre_cell(i, m.tri.node_tri, m.tri.simplices, m.tri.neighbors,
                                                  m.tri.circumcentre, inside, 1e-14 * m.spacing ** 2,
                                                  scratch[0], scratch[1], labels) > 0
                           for i in range(m.tri.n))
        assert walked_nodes >= (0.3 if name == "collinear_rows" else 0.5) * m.tri.n


def test_convex_shortcut_of_the_distortion_check_never_passes_a_crossed_polygon():
    """masscells.convex_polygon lets the distortion check skip its O(k^2) crossing test: it must call no
    self-intersecting polygon convex (stars {k/2} turn left all the way round), and call convex ones so."""
    from shallowsim.nvm.masscells import convex_polygon, self_intersecting
    rng = np.random.default_rng(1)
    convex_seen = 0
    for trial in range(3000):
        k = int(rng.integers(3, 9))
        kind = trial % 3
        if kind == 0:      # stars, slightly irregular
            angle = 4 * np.pi * np.arange(k) / k + rng.normal(0, 0.05, k)
        else:              # convex (on a circle), or anything
            angle = np.sort(rng.random(k) * 2 * np.pi) if kind == 1 else rng.random(k) * 2 * np.pi
        radius = 1.0 + (0.5 * rng.random(k) if kind == 2 else 0.0)
        vertices = np.column_stack([radius * np.cos(angle), radius * np.sin(angle)])
        ids = np.arange(k)
        if convex_polygon(ids, vertices):
            convex_seen += 1
            assert not self_intersecting(ids, vertices)
        if kind == 1:
            assert convex_polygon(ids, vertices)
    assert convex_seen >= 1000


def test_time_step_counts_wall_cells_with_their_mirror_images():
    """walls.mirrored_areas: a slip wall is a plane of symmetry, so the time step sees a wall node's cell
    with its mirror image (2 x) and a corner node's 2 pi / angle times: 4 at a right angle, 4/3 at the
    L's re-entrant corner, 6 at an equilateral triangle's corners."""
    from scipy.spatial import cKDTree
    from shallowsim.geometry import Domain
    from shallowsim.nvm import walls
    ell = Domain(2, np.array([[0, 0], [2, 0], [2, 1], [1, 1], [1, 2], [0, 2]], dtype=float))
    np.testing.assert_allclose(walls.corner_shares(ell), [4, 4, 4, 4 / 3, 4, 4], rtol=1e-12)
    triangle = Domain(2, np.array([[0, 0], [1, 0], [0.5, np.sqrt(3) / 2]]))
    np.testing.assert_allclose(walls.corner_shares(triangle), [6, 6, 6], rtol=1e-12)
    kinds = np.array([walls.INTERIOR_NODE, 0, walls.CORNER_NODE, walls.CORNER_NODE])
    corners = np.array([[0.5, 0.5], [1.0, 0.0], [1.0, 1.0], [0.0, 0.0]])   # the last two on vertices 3 and 0
    areas = walls.mirrored_areas(np.ones(4), kinds, corners, cKDTree(ell.vertices), walls.corner_shares(ell))
    np.testing.assert_allclose(areas, [1, 2, 4 / 3, 4], rtol=1e-12)

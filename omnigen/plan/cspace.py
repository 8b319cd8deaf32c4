"""Where the robot's centre may be at a fixed heading: the free area eroded by a box, and
shortest paths through it.

The crab-row planners keep the chassis heading constant (rows, crab shifts and transits all
translate it), so the footprint in every steering state they use, with the swings between
them and the clearance, fits in one axis-aligned box in the plan's frame (coverage.body). The
robot's centre may then be anywhere in the free area eroded by that box (its configuration
space): a point p is there iff p + box lies in the free area, i.e. iff the box around p meets
no boundary of the free area. `erode_box` is that set, exactly (the union of every boundary
edge swept by the box, taken away); `dilate_box` is its inverse operation, the floor a set of
centre positions covers.

A shortest path between two points of an eroded area is a polyline through its vertices
(a visibility graph): `Roadmap` holds one over the area's vertices and a fixed set of points
(the rows' ends), with the shortest paths between all of them.
"""
from __future__ import annotations

import math

import numpy as np
import shapely
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

TOUCH_MM = 0.01      # a segment along the area's boundary counts as inside (rounding of GEOS)


def _edges(geom) -> np.ndarray:
    """Every boundary edge of a (multi)polygon, shape (n, 2, 2)."""
    out = []
    for poly in getattr(geom, "geoms", [geom]):
        if poly.geom_type != "Polygon" or poly.is_empty:
            continue
        for ring in (poly.exterior, *poly.interiors):
            c = np.asarray(ring.coords)[:, :2]
            out.append(np.stack([c[:-1], c[1:]], axis=1))
    return np.concatenate(out) if out else np.zeros((0, 2, 2))


def _edge_sweeps(geom, hx: float, hy: float):
    e = _edges(geom)
    if not len(e):
        return shapely.Polygon()
    corners = np.array([(-hx, -hy), (hx, -hy), (hx, hy), (-hx, hy)])
    pts = (e[:, :, None, :] + corners[None, None, :, :]).reshape(len(e), 8, 2)
    return shapely.union_all(shapely.convex_hull(shapely.multipoints(pts)))


def _polygons(geom):
    return shapely.MultiPolygon([g for g in getattr(geom, "geoms", [geom])
                                 if g.geom_type == "Polygon" and g.area > 1e-6])


def erode_box(free, hx: float, hy: float):
    """The points p with the box [-hx, hx] x [-hy, hy] around p inside `free` (a MultiPolygon,
    maybe empty)."""
    return _polygons(shapely.difference(free, _edge_sweeps(free, hx, hy)))


def dilate_box(geom, hx: float, hy: float):
    """The Minkowski sum of `geom` and the box: the floor a box centred in `geom` touches."""
    if geom.is_empty:
        return shapely.Polygon()
    return shapely.union(geom, _edge_sweeps(geom, hx, hy))


def parts(geom) -> list:
    return [g for g in getattr(geom, "geoms", [geom]) if g.geom_type == "Polygon" and g.area > 1e-6]


class Roadmap:
    """Shortest paths in an area between its vertices and given points (`points`), by a
    visibility graph. `cost(dx, dy)` weighs a straight move (it may be anisotropic: a crab
    moves sideways only at a slant)."""

    def __init__(self, area, points, cost):
        self.area = area
        self.inside = area.buffer(TOUCH_MM, quad_segs=1)
        shapely.prepare(self.inside)
        verts = [np.asarray(r.coords)[:-1, :2] for p in parts(area) for r in (p.exterior, *p.interiors)]
        verts = np.concatenate(verts) if verts else np.zeros((0, 2))
        self.points = np.asarray(points, dtype=float).reshape(-1, 2)
        self.nodes = np.concatenate([self.points, verts])
        n = len(self.nodes)
        i, j = np.triu_indices(n, 1)
        a, b = self.nodes[i], self.nodes[j]
        lines = shapely.linestrings(np.stack([a, b], axis=1))
        ok = shapely.covers(self.inside, lines)
        same = np.all(np.abs(a - b) < 1e-9, axis=1)
        ok |= same & shapely.covers(self.inside, shapely.points(a))
        i, j = i[ok], j[ok]
        d = self.nodes[j] - self.nodes[i]
        w = np.maximum(cost(d[:, 0], d[:, 1]), 1e-9)
        g = csr_matrix((np.concatenate([w, w]), (np.concatenate([i, j]), np.concatenate([j, i]))), shape=(n, n))
        k = len(self.points)
        self.dist, self.pred = dijkstra(g, indices=np.arange(k), return_predecessors=True) if k else \
            (np.zeros((0, n)), np.zeros((0, n), dtype=int))

    def cost(self, a: int, b: int) -> float:
        """The cost from point a to point b (indices into `points`); inf: not connected."""
        return float(self.dist[a, b])

    def path(self, a: int, b: int) -> np.ndarray:
        """The polyline from point a to point b, shape (m, 2)."""
        if not math.isfinite(self.dist[a, b]):
            raise ValueError("not connected")
        out, k = [b], b
        while k != a:
            k = int(self.pred[a, k])
            out.append(k)
        return self.nodes[out[::-1]]

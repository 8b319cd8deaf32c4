"""Rooms to cover: a rectangle (`--room-mm WxH`) or a GeoJSON polygon in mm, with holes.

A room is its outline (a polygon: corners (0, 0) and (W, H) for the rectangle form) minus its
obstacles: the polygon's interior rings (furniture standing inside it) and any further
Polygon features of a FeatureCollection. The free area is what the robot may cover.

GeoJSON accepted: a Polygon geometry, a Feature holding one, or a FeatureCollection whose
first Polygon feature is the room and whose other Polygon features are obstacles. A floor of
several rooms is a FeatureCollection of Polygon features with the property "kind": "room"
that share walls, LineString features with "kind": "door" on the shared walls where a door
opens, and Polygon features of any other kind (furniture); the shared walls are thin obstacles
(WALL_MM) but where a door is.
Coordinates are millimetres in a plane (x, y); rings closed or not. Bad input is one
UserError line naming the file and what is wrong.
"""
from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass
from pathlib import Path

import shapely
from shapely.geometry import Polygon
from shapely.validation import explain_validity

from .. import inputs
from ..errors import UserError

MIN_SIDE_MM = 100.0         # a room whose larger side is below this is taken for metres
MAX_SIDE_MM = 1_000_000.0   # 1 km: beyond it, not a room in mm
# A position further than this from the origin: doubles there still resolve 1e-7 mm, but the
# planners' geometry loses a room placed 1e13 mm out (one row planned); 1000 km is far beyond
# any floor plan's origin, so such a file has its coordinates in other units or another origin.
MAX_COORD_MM = 1e9
WALL_MM = 1.0               # a wall two rooms share, as an obstacle: this thick, centred on it
ON_WALL_MM = 1.0            # a door this close to a shared wall lies on it


@dataclass(frozen=True)
class Room:
    name: str                   # for messages and plot titles
    outline: Polygon            # the room's outer boundary, holes not removed
    obstacles: tuple            # shapely Polygons (holes and obstacle features), clipped to the room
    free: shapely.Geometry      # outline minus obstacles: what may be covered

    @property
    def free_area_mm2(self) -> float:
        return float(self.free.area)

    @property
    def blocked(self):
        """Everything the robot must not touch: outside the outline, and the obstacles (as a
        geometry to intersect with: the outline's complement within a generous box)."""
        x0, y0, x1, y1 = self.outline.bounds
        pad = max(x1 - x0, y1 - y0)
        box = shapely.box(x0 - pad, y0 - pad, x1 + pad, y1 + pad)
        return box.difference(self.free)


def _make(name: str, outline: Polygon, obstacles, where: str) -> Room:
    obs = []
    for i, o in enumerate(obstacles):
        clipped = o.intersection(outline)
        if clipped.is_empty or clipped.area <= 0:
            raise UserError(f"{where}: obstacle {i + 1} lies outside the room (got an obstacle with bounds "
                            f"{_fmt_bounds(o.bounds)}; expected it inside the room's outline "
                            f"{_fmt_bounds(outline.bounds)})")
        obs.append(clipped)
    free = shapely.difference(Polygon(outline.exterior), shapely.union_all(
        [Polygon(r) for r in outline.interiors] + obs)) if (obs or outline.interiors) else Polygon(outline.exterior)
    if free.is_empty or free.area <= 0:
        raise UserError(f"{where}: the room has no free area (got obstacles covering all of it; expected "
                        "some floor to cover)")
    holes = [Polygon(r) for r in outline.interiors] + obs
    return Room(name, Polygon(outline.exterior), tuple(holes), free)


def _fmt_bounds(b) -> str:
    return f"({b[0]:g}, {b[1]:g})-({b[2]:g}, {b[3]:g}) mm"


def rectangle(width_mm: float, height_mm: float, obstacles=(), name: str | None = None) -> Room:
    """A W x H mm room with corners (0, 0) and (W, H); obstacles as shapely polygons."""
    return _make(name or f"{width_mm:g} x {height_mm:g} mm", shapely.box(0, 0, width_mm, height_mm),
                 obstacles, "--room-mm")


def parse_room_mm(text: str, option: str = "--room-mm") -> Room:
    """The `--room-mm WxH` form: two positive numbers of millimetres."""
    m = re.fullmatch(r"\s*([0-9]+(?:\.[0-9]*)?)\s*[xX×]\s*([0-9]+(?:\.[0-9]*)?)\s*", str(text))
    if not m:
        raise UserError(f"{option}: not a room size (got {text!r}; expected WIDTHxHEIGHT in mm, e.g. 3000x2000)")
    w, h = float(m.group(1)), float(m.group(2))
    for v in (w, h):
        if not (math.isfinite(v) and v > 0):
            raise UserError(f"{option}: not a positive size (got {text!r}; expected WIDTHxHEIGHT in mm, "
                            "e.g. 3000x2000)")
    if max(w, h) < MIN_SIDE_MM:
        raise UserError(f"{option}: {w:g} x {h:g} looks like metres, not millimetres (got {text!r}; "
                        f"expected mm, e.g. {w * 1000:g}x{h * 1000:g})")
    if max(w, h) > MAX_SIDE_MM:
        raise UserError(f"{option}: larger than 1 km (got {text!r}; expected WIDTHxHEIGHT in mm)")
    return rectangle(w, h)


# ---- GeoJSON -------------------------------------------------------------------------------------
def _ring(where: str, what: str, coords, closed: bool = True) -> list[tuple[float, float]]:
    if not isinstance(coords, list):
        raise UserError(f"{where}: {what}: not a list of positions (got {type(coords).__name__}; expected "
                        "[[x, y], ...] in mm)")
    pts = []
    for j, p in enumerate(coords):
        if (not isinstance(p, list) or len(p) < 2
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in p[:2])):
            raise UserError(f"{where}: {what}, position {j + 1}: not [x, y] numbers (got {_short(p)}; expected "
                            "[x_mm, y_mm])")
        try:
            x, y = float(p[0]), float(p[1])
        except OverflowError:       # an integer of 400 digits: JSON has no limit, doubles have
            x = y = math.inf
        if not (math.isfinite(x) and math.isfinite(y)):
            raise UserError(f"{where}: {what}, position {j + 1}: not finite (got {_short(p)}; expected finite mm)")
        if max(abs(x), abs(y)) > MAX_COORD_MM:
            raise UserError(f"{where}: {what}, position {j + 1}: more than 1000 km from the origin (got "
                            f"{_short(p)}; expected mm of a floor plan whose origin is near the room)")
        pts.append((x, y))
    if not closed:
        if len(set(pts)) < 2:
            raise UserError(f"{where}: {what}: fewer than 2 distinct positions (got {len(set(pts))}; expected "
                            "[[x, y], [x, y]] in mm)")
        return pts
    if len(pts) > 1 and pts[0] == pts[-1]:
        pts = pts[:-1]
    if len(set(pts)) < 3:
        raise UserError(f"{where}: {what}: fewer than 3 distinct corners (got {len(set(pts))}; expected a "
                        "closed ring of at least 3 corners)")
    return pts


def _short(value, limit: int = 60) -> str:
    """repr(value) cut to `limit` characters: an error line stays one readable line."""
    text = repr(value)
    return text if len(text) <= limit else text[:limit - 3] + "..."


def _polygon(where: str, what: str, geometry) -> Polygon:
    if not isinstance(geometry, dict) or geometry.get("type") != "Polygon":
        got = geometry.get("type") if isinstance(geometry, dict) else type(geometry).__name__
        raise UserError(f"{where}: {what}: not a Polygon (got {_short(got)}; expected a GeoJSON Polygon)")
    rings = geometry.get("coordinates")
    if not isinstance(rings, list) or not rings:
        raise UserError(f"{where}: {what}: no coordinates (got {_short(rings)}; expected [[[x, y], ...]] in mm)")
    shell = _ring(where, f"{what}, outer ring", rings[0])
    holes = [_ring(where, f"{what}, hole {i}", r) for i, r in enumerate(rings[1:], start=1)]
    poly = Polygon(shell)
    if shapely.convex_hull(shapely.multipoints(shell)).area <= 0:
        raise UserError(f"{where}: {what}: the outer ring encloses no area (got corners on one line; "
                        "expected a room outline)")
    if not poly.is_valid or poly.area <= 0:
        raise UserError(f"{where}: {what}: the outer ring is not a simple polygon ({explain_validity(poly)}; "
                        "expected a ring that does not cross itself)")
    for i, h in enumerate(holes, start=1):
        hp = Polygon(h)
        if not hp.is_valid or hp.area <= 0:
            raise UserError(f"{where}: {what}, hole {i}: not a simple polygon ({explain_validity(hp)}; "
                            "expected a ring that does not cross itself)")
        if not poly.contains(hp):
            raise UserError(f"{where}: {what}, hole {i}: not inside the outer ring (got a hole with bounds "
                            f"{_fmt_bounds(hp.bounds)}; expected it within {_fmt_bounds(poly.bounds)})")
    full = Polygon(shell, holes)
    if not full.is_valid:
        raise UserError(f"{where}: {what}: holes overlap or touch the outline ({explain_validity(full)}; "
                        "expected separate holes inside the outline)")
    return full


def room_from_geojson(data, where: str) -> Room:
    """A Room from parsed GeoJSON (where: the file name, for messages)."""
    if not isinstance(data, dict):
        raise UserError(f"{where}: not a GeoJSON object (got {type(data).__name__}; expected a Polygon, Feature "
                        "or FeatureCollection)")
    kind = data.get("type")
    if kind == "Polygon":
        polys = [_polygon(where, "room", data)]
    elif kind == "Feature":
        polys = [_polygon(where, "room", data.get("geometry"))]
    elif kind == "FeatureCollection":
        feats = data.get("features")
        if not isinstance(feats, list) or not feats:
            raise UserError(f"{where}: FeatureCollection has no features (got {_short(feats)}; expected the room "
                            "Polygon first, then obstacles)")
        if any(isinstance(f, dict) and _kind(f) == "room" for f in feats):
            return _floor(feats, where)
        polys = []
        for i, f in enumerate(feats, start=1):
            if not isinstance(f, dict) or f.get("type") != "Feature":
                raise UserError(f"{where}: feature {i}: not a Feature (got {f!r:.60}; expected "
                                '{"type": "Feature", "geometry": {...}})')
            if _kind(f) == "door":
                raise UserError(f"{where}: feature {i} (door): a door without rooms (got no feature with "
                                '"kind": "room"; expected the rooms it joins as Polygon features with "kind": '
                                '"room")')
            polys.append(_polygon(where, "room" if i == 1 else f"feature {i} (obstacle)", f.get("geometry")))
    else:
        raise UserError(f"{where}: not a GeoJSON polygon (got type {_short(kind)}; expected Polygon, Feature or "
                        "FeatureCollection)")
    room, obstacles = polys[0], polys[1:]
    _check_size(where, room)
    # an obstacle feature against a wall is clipped to the room (_make)
    return _make(Path(where).name, room, [Polygon(o.exterior) for o in obstacles], where)


def _kind(feature) -> str | None:
    """A feature's "kind", as typed but for case and surrounding blanks ("Room", "door ")."""
    props = feature.get("properties")
    kind = props.get("kind") if isinstance(props, dict) else None
    return kind.strip().lower() if isinstance(kind, str) else None


def _check_size(where: str, poly) -> None:
    x0, y0, x1, y1 = poly.bounds
    side = max(x1 - x0, y1 - y0)
    if side < MIN_SIDE_MM:
        raise UserError(f"{where}: the room is {x1 - x0:g} x {y1 - y0:g} units: that looks like metres (got "
                        f"coordinates up to {side:g}; expected millimetres, e.g. {(x1 - x0) * 1000:g} x "
                        f"{(y1 - y0) * 1000:g})")
    if side > MAX_SIDE_MM:
        raise UserError(f"{where}: the room is {side / 1e6:g} km across (got coordinates up to {side:g}; "
                        "expected millimetres of a room)")


def _floor(feats, where: str) -> Room:
    """Several rooms ("kind": "room") sharing walls, doors ("kind": "door" LineStrings) on them,
    furniture (other Polygons): one floor."""
    rooms, doors, furniture = [], [], []
    for i, f in enumerate(feats, start=1):
        if not isinstance(f, dict) or f.get("type") != "Feature":
            raise UserError(f"{where}: feature {i}: not a Feature (got {f!r:.60}; expected "
                            '{"type": "Feature", "geometry": {...}})')
        k, geom = _kind(f), f.get("geometry")
        if k == "door":
            if not isinstance(geom, dict) or geom.get("type") != "LineString":
                got = geom.get("type") if isinstance(geom, dict) else type(geom).__name__
                raise UserError(f"{where}: feature {i} (door): not a LineString (got {_short(got)}; expected the door's "
                                "opening as a LineString on a wall two rooms share)")
            pts = _ring(where, f"feature {i} (door)", geom.get("coordinates"), closed=False)
            line = shapely.LineString(pts)
            if line.length <= 0:
                raise UserError(f"{where}: feature {i} (door): has no length (got {_short(pts)}; expected a door's width)")
            doors.append((i, line))
        elif k == "room":
            rooms.append((i, _polygon(where, f"feature {i} (room)", geom)))
        else:
            furniture.append(_polygon(where, f"feature {i} (obstacle)", geom))
    for a in range(len(rooms)):
        for b in range(a + 1, len(rooms)):
            (i, p), (j, q) = rooms[a], rooms[b]
            if p.intersection(q).area > 1e-6:
                raise UserError(f"{where}: features {i} and {j} (rooms) overlap (got {p.intersection(q).area / 1e6:.3g} "
                                "m² in both; expected rooms that meet only at their walls)")
    floor = shapely.union_all([Polygon(p.exterior) for _, p in rooms])
    if floor.geom_type != "Polygon":
        raise UserError(f"{where}: the rooms do not make one floor (got {len(getattr(floor, 'geoms', [floor]))} "
                        "separate parts; expected rooms that share walls)")
    _check_size(where, floor)
    shared = shapely.union_all([p.boundary.intersection(q.boundary) for a, (_, p) in enumerate(rooms)
                                for (_, q) in rooms[a + 1:]])
    shared = shapely.union_all([g for g in getattr(shared, "geoms", [shared]) if g.length > 0]) \
        if not shared.is_empty else shared
    for i, line in doors:
        if shared.is_empty or line.difference(shared.buffer(ON_WALL_MM, cap_style="flat")).length > 1e-6:
            raise UserError(f"{where}: feature {i} (door): not on a wall two rooms share (got a door from "
                            f"{_fmt_pt(line.coords[0])} to {_fmt_pt(line.coords[-1])}; expected it along a wall "
                            "where two room polygons meet)")
    walls = shared.difference(shapely.union_all([d.buffer(ON_WALL_MM, cap_style="flat") for _, d in doors])) \
        if doors else shared
    wall = walls.buffer(WALL_MM / 2, cap_style="flat") if not walls.is_empty else None
    holes = [Polygon(r) for _, p in rooms for r in p.interiors]
    obstacles = holes + [Polygon(o.exterior) for o in furniture] + ([wall] if wall is not None else [])
    name = Path(where).name
    return _make(name, Polygon(floor.exterior, [r for r in floor.interiors]), obstacles, where)


def _fmt_pt(p) -> str:
    return f"({p[0]:g}, {p[1]:g}) mm"


def load_room(path: str | Path) -> Room:
    """Read a GeoJSON room file (mm)."""
    p = Path(path)
    try:
        # utf-8-sig: a byte-order mark, as Windows editors write one, is not part of the JSON
        text = inputs.read_text(p, encoding="utf-8-sig")
    except FileNotFoundError:
        raise UserError(f"{path}: not found (got {str(path)!r}; expected a GeoJSON room file in mm)") from None
    except (OSError, UnicodeDecodeError) as e:
        raise UserError(f"{path}: cannot be read ({e}; expected a readable UTF-8 GeoJSON file)") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as e:
        raise UserError(f"{path}: not JSON (line {e.lineno} column {e.colno}: {e.msg}; expected a GeoJSON "
                        "Polygon in mm)") from None
    except RecursionError:
        raise UserError(f"{path}: not GeoJSON (got arrays or objects nested too deep for a room; expected a "
                        "GeoJSON Polygon in mm)") from None
    return room_from_geojson(data, str(path))

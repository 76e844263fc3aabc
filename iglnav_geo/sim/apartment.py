"""Procedural multi-room apartments: ``builtin:apartment-SEED``.

Layout (world z-up, metres, floor at z = 0): a corridor along +x, rooms on both sides of it, each opening onto the
corridor through a doorway; some neighbouring rooms also share a doorway. Walls are 0.1 m thick boxes, 2.6 m high,
doorways 0.9-1.1 m wide and 2.1 m high (a lintel above). Each room has its own floor (wood or tiles) and wallpaper,
furniture (tables on legs, beds/sofas, cabinets, boxes) kept clear of the doorways, and unique 'paintings' on its
walls so that views are distinctive. Everything is UV-textured (``sim.textures``); the same seed gives the same
apartment.

Texture (``textures="photo"``, the default): floors, furniture wood, fabric, pictures on the walls (2-5 per room
and on the corridor walls) and clutter on tables and cabinets (books, boxes) are cut from real photographs that
ship inside installed packages (:func:`iglnav_geo.sim.textures.photo_library`); painted walls carry a faint
large-scale photo luminance and no fine grain. Every wall face has its own texture spanning the whole face (no
repeat; the room's colour varied per face, a quarter of the faces an accent colour) and pictures 0.2-1.0 m apart
along every wall, so that no two walls look alike and few views show a bare wall (``iglnav bench texture``).
Procedural noise makes ORB corners out of grain that no map render reproduces. ``textures="procedural"`` builds
a purely procedural look. The layout is the same in both:
the layout generator draws the procedural textures either way (so its random stream is unchanged) and the photo
textures, extra pictures and clutter come from a second stream seeded ``(seed, 1)``.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from iglnav_geo.sim import textures as tx

WALL_T = 0.1
WALL_H = 2.6
DOOR_H = 2.1


@dataclass
class _Builder:
    vertices: list = field(default_factory=list)
    triangles: list = field(default_factory=list)
    uvs: list = field(default_factory=list)
    mats: list = field(default_factory=list)
    textures: list = field(default_factory=list)
    tex_scale: list = field(default_factory=list)  # metres covered by one texture repeat
    tex_origin: list = field(default_factory=list)  # world coordinate (along a wall face) of the texture's u = 0
    trng: object = None  # the photo-texture stream (None: procedural textures only)

    def tex(self, procedural: np.ndarray, photo_fn, *args) -> np.ndarray:
        """The photo texture ``photo_fn(trng, *args)`` when photo textures are on and photos exist, else the
        procedural image (always drawn by the caller, so that the layout stream stays the same)."""
        if self.trng is None or not tx.photo_paths():
            return procedural
        return photo_fn(self.trng, *args)

    def material(self, img: np.ndarray, scale_m: float, origin_m: float = 0.0) -> int:
        self.textures.append(img)
        self.tex_scale.append(float(scale_m))
        self.tex_origin.append(float(origin_m))
        return len(self.textures) - 1

    def quad(self, p, uv, mat: int) -> None:
        """Four corners ``p (4, 3)`` in order around the quad, their ``uv (4, 2)``."""
        base = len(self.vertices)
        self.vertices.extend(np.asarray(p, dtype=np.float64))
        self.triangles.append([base, base + 1, base + 2])
        self.triangles.append([base, base + 2, base + 3])
        uv = np.asarray(uv, dtype=np.float64)
        self.uvs.append(uv[[0, 1, 2]])
        self.uvs.append(uv[[0, 2, 3]])
        self.mats.extend([mat, mat])

    def box(self, lo, hi, mats, skip=("-z",)) -> None:
        """Axis-aligned box; ``mats`` is one material id or a dict face ('+x', '-x', ...) -> id (default key '*')."""
        (x0, y0, z0), (x1, y1, z1) = lo, hi
        if not isinstance(mats, dict):
            mats = {"*": mats}
        for face in ("+x", "-x", "+y", "-y", "+z", "-z"):
            if face in skip:
                continue
            m = mats.get(face, mats.get("*"))
            s = self.tex_scale[m]
            o = self.tex_origin[m]  # walls: u runs along the face from the material's origin
            if face[1] == "x":
                x = x1 if face[0] == "+" else x0
                p = [(x, y0, z1), (x, y1, z1), (x, y1, z0), (x, y0, z0)]
                uv = [((y0 - o) / s, (WALL_H - z1) / s), ((y1 - o) / s, (WALL_H - z1) / s),
                      ((y1 - o) / s, (WALL_H - z0) / s), ((y0 - o) / s, (WALL_H - z0) / s)]
            elif face[1] == "y":
                y = y1 if face[0] == "+" else y0
                p = [(x0, y, z1), (x1, y, z1), (x1, y, z0), (x0, y, z0)]
                uv = [((x0 - o) / s, (WALL_H - z1) / s), ((x1 - o) / s, (WALL_H - z1) / s),
                      ((x1 - o) / s, (WALL_H - z0) / s), ((x0 - o) / s, (WALL_H - z0) / s)]
            else:
                z = z1 if face[0] == "+" else z0
                p = [(x0, y0, z), (x1, y0, z), (x1, y1, z), (x0, y1, z)]
                uv = [(x0 / s, y0 / s), (x1 / s, y0 / s), (x1 / s, y1 / s), (x0 / s, y1 / s)]
            self.quad(p, uv, m)


@dataclass
class Room:
    name: str
    x0: float
    x1: float
    y0: float
    y1: float
    doors: list = field(default_factory=list)  # (axis 'x'|'y', wall coordinate, a, b): gaps in walls of this room


def _wall(b: _Builder, axis: str, c: float, a0: float, a1: float, gaps, mat_neg: int, mat_pos: int) -> None:
    """A wall along ``axis`` ('x': the line y = c from x = a0 to a1; 'y': x = c) with doorway ``gaps [(a, b)]``.

    ``mat_neg`` is the material of the face towards the negative side of the other axis, ``mat_pos`` the other.
    """
    h = WALL_T / 2
    cuts = [a0] + [v for g in sorted(gaps) for v in g] + [a1]
    solid = [(cuts[i], cuts[i + 1]) for i in range(0, len(cuts), 2)]
    other = "y" if axis == "x" else "x"
    mats = {f"-{other}": mat_neg, f"+{other}": mat_pos, "*": mat_neg}
    for s0, s1 in solid:
        if s1 - s0 < 1e-6:
            continue
        if axis == "x":
            b.box((s0, c - h, 0.0), (s1, c + h, WALL_H), mats)
        else:
            b.box((c - h, s0, 0.0), (c + h, s1, WALL_H), mats)
    for g0, g1 in gaps:  # lintels
        if axis == "x":
            b.box((g0, c - h, DOOR_H), (g1, c + h, WALL_H), mats, skip=())
        else:
            b.box((c - h, g0, DOOR_H), (c + h, g1, WALL_H), mats, skip=())


def _split(rng: np.random.Generator, length: float, lo: float, hi: float) -> list[float]:
    """Cut ``length`` into pieces in [lo, hi] (the last one absorbs the rest when possible)."""
    cuts = [0.0]
    while length - cuts[-1] > hi:
        rest = length - cuts[-1]
        w = rest / 2.0 if rest <= 2 * lo else rng.uniform(lo, min(hi, rest - lo))
        cuts.append(cuts[-1] + w)
    cuts.append(length)
    return cuts


def _furnish(b: _Builder, rng: np.random.Generator, room: Room, mats: dict, keep_clear: list) -> None:
    """Place 2-4 pieces of furniture in ``room`` avoiding ``keep_clear`` rectangles (x0, x1, y0, y1)."""
    placed = list(keep_clear)
    tops = []  # (x0, x1, y0, y1, z) of table and cabinet tops: places for clutter
    m = WALL_T / 2 + 0.02
    ix0, ix1, iy0, iy1 = room.x0 + m, room.x1 - m, room.y0 + m, room.y1 - m
    kinds = ["cabinet", "bed", "table", "box", "table", "cabinet"]
    n = int(rng.integers(2, 5))
    for kind in list(rng.permutation(kinds))[:n]:
        for _ in range(40):
            if kind == "table":
                w, d = rng.uniform(0.7, 1.3), rng.uniform(0.6, 0.9)
                x = rng.uniform(ix0 + 0.6, max(ix0 + 0.61, ix1 - 0.6 - w))
                y = rng.uniform(iy0 + 0.6, max(iy0 + 0.61, iy1 - 0.6 - d))
            else:
                if kind == "cabinet":
                    w, d = rng.uniform(0.6, 1.4), rng.uniform(0.35, 0.5)
                elif kind == "bed":
                    w, d = rng.uniform(1.4, 2.0), rng.uniform(0.8, 1.4)
                else:
                    w, d = rng.uniform(0.4, 0.7), rng.uniform(0.4, 0.7)
                if rng.random() < 0.5:
                    w, d = d, w
                side = int(rng.integers(0, 4))  # against a wall
                if side == 0:
                    x, y = rng.uniform(ix0, ix1 - w), iy0
                elif side == 1:
                    x, y = rng.uniform(ix0, ix1 - w), iy1 - d
                elif side == 2:
                    x, y = ix0, rng.uniform(iy0, iy1 - d)
                else:
                    x, y = ix1 - w, rng.uniform(iy0, iy1 - d)
            r = (x, x + w, y, y + d)
            if r[0] < ix0 or r[1] > ix1 or r[2] < iy0 or r[3] > iy1:
                continue
            if any(r[0] < q[1] + 0.5 and q[0] < r[1] + 0.5 and r[2] < q[3] + 0.5 and q[2] < r[3] + 0.5
                   for q in placed):
                continue
            placed.append(r)
            if kind == "table":
                top, leg = rng.uniform(0.7, 0.78), 0.05
                b.box((x, y, top - 0.04), (x + w, y + d, top), mats["wood"], skip=())
                tops.append((x, x + w, y, y + d, top))
                for lx, ly in ((x, y), (x + w - leg, y), (x, y + d - leg), (x + w - leg, y + d - leg)):
                    b.box((lx, ly, 0.0), (lx + leg, ly + leg, top - 0.04), mats["wood"], skip=("-z", "+z"))
            elif kind == "cabinet":
                hc = rng.uniform(1.2, 1.9)
                b.box((x, y, 0.0), (x + w, y + d, hc), mats["wood"])
                tops.append((x, x + w, y, y + d, hc))
            elif kind == "bed":
                h = rng.uniform(0.45, 0.6)
                b.box((x, y, 0.0), (x + w, y + d, h), mats["fabric"])
            else:
                b.box((x, y, 0.0), (x + w, y + d, rng.uniform(0.4, 0.9)), mats["box"])
            break
    return tops


def _clutter(b: _Builder, rng: np.random.Generator, tops: list) -> None:
    """Books and boxes (photo-textured, each its own crop) standing on table and cabinet tops."""
    for x0, x1, y0, y1, z in tops:
        for _ in range(int(rng.integers(1, 4))):
            w, d, h = rng.uniform(0.1, 0.35), rng.uniform(0.08, 0.3), rng.uniform(0.05, 0.35)
            if x1 - x0 < w + 0.04 or y1 - y0 < d + 0.04:
                continue
            x, y = rng.uniform(x0 + 0.02, x1 - w - 0.02), rng.uniform(y0 + 0.02, y1 - d - 0.02)
            m = b.material(tx.photo_crop(rng, 128), max(w, d, h))
            b.box((x, y, z), (x + w, y + d, z + h), m)


def _paintings(b: _Builder, rng: np.random.Generator, room: Room, gap: float = 0.01) -> None:
    """Two or three unique paintings on the room's walls, clear of doorways, ``gap`` in front of the wall."""
    o = WALL_T / 2 + gap
    walls = [("x", room.y0 + o, room.x0, room.x1, +1), ("x", room.y1 - o, room.x0, room.x1, -1),
             ("y", room.x0 + o, room.y0, room.y1, +1), ("y", room.x1 - o, room.y0, room.y1, -1)]
    for k in rng.permutation(4)[: int(rng.integers(2, 4))]:
        axis, c, a0, a1, _ = walls[k]
        w, h = rng.uniform(0.5, 1.0), rng.uniform(0.4, 0.8)
        if a1 - a0 - 0.6 < w:  # a short wall (the corridor's ends)
            continue
        for _ in range(20):
            a = rng.uniform(a0 + 0.3, a1 - 0.3 - w)
            if a < a0 + 0.3:
                break
            wall_c = room.y0 if (axis == "x" and k == 0) else room.y1 if axis == "x" else \
                room.x0 if k == 2 else room.x1
            if any(d[0] == axis and abs(d[1] - wall_c) < 1e-6 and a < d[3] + 0.1 and d[2] < a + w + 0.1
                   for d in room.doors):
                continue
            z0 = rng.uniform(1.0, 1.5)
            z1 = min(z0 + h, WALL_H - 0.2)
            m = b.material(b.tex(tx.painting(rng, 256), tx.photo_painting, 256, w / max(h, 1e-6)), 1.0)
            if axis == "x":
                p = [(a, c, z1), (a + w, c, z1), (a + w, c, z0), (a, c, z0)]
            else:
                p = [(c, a, z1), (c, a + w, z1), (c, a + w, z0), (c, a, z0)]
            b.quad(p, [(0, 0), (1, 0), (1, 1), (0, 1)], m)
            break


def _wall_decor(b: _Builder, rng: np.random.Generator, room: Room, gap: float = 0.026) -> None:
    """Pictures along every wall of ``room`` (photo crops, 0.3-1.1 m wide, 0.2-1.0 m apart, at varied heights),
    clear of its doorways: real rooms rarely show a bare wall, and no two walls look alike."""
    o = WALL_T / 2 + gap
    walls = [("x", room.y0, room.y0 + o, room.x0, room.x1), ("x", room.y1, room.y1 - o, room.x0, room.x1),
             ("y", room.x0, room.x0 + o, room.y0, room.y1), ("y", room.x1, room.x1 - o, room.y0, room.y1)]
    for axis, wall_c, c, a0, a1 in walls:
        doors = [(d[2], d[3]) for d in room.doors if d[0] == axis and abs(d[1] - wall_c) < 1e-6]
        a = a0 + rng.uniform(0.15, 0.6)
        while True:
            w, h = rng.uniform(0.3, 1.1), rng.uniform(0.3, 0.9)
            if a + w > a1 - 0.15:
                break
            if any(a < d1 + 0.1 and d0 < a + w + 0.1 for d0, d1 in doors):
                a += 0.2
                continue
            z0 = rng.uniform(0.8, 1.6) if h > 0.5 else rng.uniform(0.35, 1.9)
            z1 = min(z0 + h, WALL_H - 0.15)
            m = b.material(tx.photo_painting(rng, 256, w / max(z1 - z0, 1e-6)), 1.0)
            if axis == "x":
                p = [(a, c, z1), (a + w, c, z1), (a + w, c, z0), (a, c, z0)]
            else:
                p = [(c, a, z1), (c, a + w, z1), (c, a + w, z0), (c, a, z0)]
            b.quad(p, [(0, 0), (1, 0), (1, 1), (0, 1)], m)
            a += w + rng.uniform(0.2, 1.0)


@dataclass
class _Layout:
    """The apartment's plan: corridor length ``L`` (along +x) and width ``Wc``, south / north room depths ``Ds`` /
    ``Dn``, and the rooms on both sides (south: y < 0, north: y > Wc)."""
    L: float
    Wc: float
    Ds: float
    Dn: float
    rooms: list


@dataclass
class _Materials:
    """Material ids shared by the builder's steps."""
    corridor_floor: int
    corridor_wall: int
    ceiling: int
    furniture: dict
    outer: int
    room_floor: dict = field(default_factory=dict)
    room_wall: dict = field(default_factory=dict)


class _WallFaces:
    """Materials of single wall faces. Photo mode: every face gets its own texture spanning it without repeating (its
    owner's colour varied per face, a quarter of the faces an accent colour); procedural mode: the owner's paper."""

    def __init__(self, b: _Builder, rooms: list):
        self.b = b
        self.photo = b.trng is not None and bool(tx.photo_paths())
        self.hue = {r.name: tx.random_color(b.trng, 130, 235) for r in rooms} if self.photo else {}
        if self.photo:
            self.hue["corridor"] = tx.random_color(b.trng, 130, 235)

    def __call__(self, owner: str, fallback: int, a0: float, a1: float) -> int:
        """The material of one wall face of ``owner`` (a room name or 'corridor') from a0 to a1 along it."""
        if not self.photo:
            return fallback
        t = self.b.trng
        color = tx.random_color(t, 60, 235) if t.random() < 0.25 else np.clip(self.hue[owner] + t.normal(0, 14, 3),
                                                                                40, 245)
        span = max(a1 - a0, WALL_H) + 0.05
        img = tx.photo_wall(t, 768 if span > 3.2 else 512, amplitude=float(t.uniform(0.15, 0.32)), base=color)
        return self.b.material(img, span, origin_m=a0)


def _plan(rng: np.random.Generator) -> _Layout:
    """Draw the corridor and cut both sides of it into rooms."""
    L = rng.uniform(8.0, 12.0)
    Wc = rng.uniform(1.3, 1.7)
    Ds, Dn = rng.uniform(3.0, 4.5), rng.uniform(3.0, 4.5)
    cut_s = _split(rng, L, 2.8, 4.5)
    cut_n = _split(rng, L, 2.8, 4.5)
    rooms: list[Room] = []
    for side, cuts, ya, yb in (("s", cut_s, -Ds, 0.0), ("n", cut_n, Wc, Wc + Dn)):
        for i in range(len(cuts) - 1):
            rooms.append(Room(f"{side}{i}", cuts[i], cuts[i + 1], ya, yb))
    return _Layout(L, Wc, Ds, Dn, rooms)


def _shared_materials(b: _Builder, rng: np.random.Generator) -> _Materials:
    """Corridor floor and walls, ceiling, furniture and the outer walls' paper."""
    corridor_floor = b.material(b.tex(tx.tiles(rng, 512, 4), tx.photo_wood, 512, 4), 1.2)
    corridor_wall = b.material(b.tex(tx.wallpaper(rng, 512), tx.photo_wall, 512), 2.0)
    ceiling = b.material(b.tex(tx.wallpaper(rng, 256), tx.photo_wall, 512, 0.12), 3.0)
    furn = {"wood": b.material(b.tex(tx.wood(rng, 256, 2), tx.photo_wood, 256, 2), 1.0),
            "fabric": b.material(b.tex(tx.fabric(rng, 256), tx.photo_fabric, 256), 0.8),
            "box": b.material(b.tex(tx.tiles(rng, 256, 2), tx.photo_fabric, 256), 0.6)}
    outer = b.material(tx.wallpaper(rng, 512), 2.0)
    return _Materials(corridor_floor, corridor_wall, ceiling, furn, outer)


def _room_materials(b: _Builder, rng: np.random.Generator, rooms: list, mats: _Materials) -> None:
    """Each room's floor (wood or tiles) and wallpaper, into ``mats.room_floor`` / ``mats.room_wall``."""
    for r in rooms:
        proc = tx.wood(rng, 512, 4) if rng.random() < 0.6 else tx.tiles(rng, 512, 4)
        mats.room_floor[r.name] = b.material(b.tex(proc, tx.photo_wood, 512, 4), rng.uniform(1.0, 2.0))
        proc = tx.wallpaper(rng, 512)
        mats.room_wall[r.name] = b.material(b.tex(proc, tx.photo_wall, 512) if b.trng is None
                                            or b.trng.random() < 0.7 else proc, rng.uniform(1.5, 2.5))


def _corridor_doors(rng: np.random.Generator, lay: _Layout) -> None:
    """One doorway from every room onto the corridor (appended to the room's ``doors``)."""
    for r in lay.rooms:
        dw = rng.uniform(0.9, 1.1)
        a = rng.uniform(r.x0 + 0.35, r.x1 - 0.35 - dw)
        r.doors.append(("x", 0.0 if r.name[0] == "s" else lay.Wc, a, a + dw))


def _corridor_walls(b: _Builder, lay: _Layout, mats: _Materials, face: _WallFaces) -> None:
    """The corridor's two long walls, one piece per room so that each room's face has its own paper; the face
    towards the corridor gets the corridor's."""
    for wall_y, side in ((0.0, "s"), (lay.Wc, "n")):
        for r in [q for q in lay.rooms if q.name[0] == side]:
            g = [d[2:] for d in r.doors if d[0] == "x" and abs(d[1] - wall_y) < 1e-9]
            room_side = face(r.name, mats.room_wall[r.name], r.x0, r.x1)
            corr_side = face("corridor", mats.corridor_wall, r.x0, r.x1)
            neg, pos = (room_side, corr_side) if side == "s" else (corr_side, room_side)
            _wall(b, "x", wall_y, r.x0, r.x1, g, neg, pos)


def _partitions(b: _Builder, rng: np.random.Generator, lay: _Layout, mats: _Materials, face: _WallFaces) -> None:
    """Walls between neighbouring rooms, 40 % of them with a doorway."""
    for side in ("s", "n"):
        row = [q for q in lay.rooms if q.name[0] == side]
        for left, right in zip(row[:-1], row[1:]):
            gaps = []
            if rng.random() < 0.4:
                dw = rng.uniform(0.9, 1.0)
                a = rng.uniform(left.y0 + 0.4, left.y1 - 0.4 - dw)
                gaps = [(a, a + dw)]
                left.doors.append(("y", left.x1, a, a + dw))
                right.doors.append(("y", right.x0, a, a + dw))
            m_left = face(left.name, mats.room_wall[left.name], left.y0, left.y1)
            m_right = face(right.name, mats.room_wall[right.name], right.y0, right.y1)
            _wall(b, "y", left.x1, left.y0, left.y1, gaps, m_left, m_right)


def _outer_walls(b: _Builder, lay: _Layout, mats: _Materials, face: _WallFaces) -> None:
    """The outer walls: the outer paper outside, the room's or the corridor's inside."""
    y_lo, y_hi = -lay.Ds, lay.Wc + lay.Dn
    for r in lay.rooms:
        m_in = face(r.name, mats.room_wall[r.name], r.x0, r.x1)
        if r.name[0] == "s":
            _wall(b, "x", y_lo, r.x0, r.x1, [], mats.outer, m_in)
        else:
            _wall(b, "x", y_hi, r.x0, r.x1, [], m_in, mats.outer)
    for x, sign in ((0.0, -1), (lay.L, +1)):
        for r in lay.rooms:
            if abs((r.x0 if sign < 0 else r.x1) - x) < 1e-9:
                m_in = face(r.name, mats.room_wall[r.name], r.y0, r.y1)
                _wall(b, "y", x, r.y0, r.y1, [], mats.outer if sign < 0 else m_in, m_in if sign < 0 else mats.outer)
        m_in = face("corridor", mats.corridor_wall, 0.0, lay.Wc)
        _wall(b, "y", x, 0.0, lay.Wc, [], mats.outer if sign < 0 else m_in, m_in if sign < 0 else mats.outer)


def _floors_and_ceiling(b: _Builder, lay: _Layout, mats: _Materials) -> None:
    """The corridor's and every room's floor at z = 0, one ceiling over everything at the wall height."""
    def floor(x0, x1, y0, y1, m):
        s = b.tex_scale[m]
        b.quad([(x0, y0, 0.0), (x1, y0, 0.0), (x1, y1, 0.0), (x0, y1, 0.0)],
               [(x0 / s, y0 / s), (x1 / s, y0 / s), (x1 / s, y1 / s), (x0 / s, y1 / s)], m)

    floor(0.0, lay.L, 0.0, lay.Wc, mats.corridor_floor)
    for r in lay.rooms:
        floor(r.x0, r.x1, r.y0, r.y1, mats.room_floor[r.name])
    s = b.tex_scale[mats.ceiling]
    y_lo, y_hi, L = -lay.Ds, lay.Wc + lay.Dn, lay.L
    b.quad([(0, y_lo, WALL_H), (0, y_hi, WALL_H), (L, y_hi, WALL_H), (L, y_lo, WALL_H)],
           [(0, y_lo / s), (0, y_hi / s), (L / s, y_hi / s), (L / s, y_lo / s)], mats.ceiling)


def _furniture_and_pictures(b: _Builder, rng: np.random.Generator, lay: _Layout, mats: _Materials) -> None:
    """Furniture and paintings in every room, clear of doorways (a 1.2 m deep zone on both sides); in photo mode
    also clutter, more pictures and pictures in the corridor, all from the photo stream (the layout stays)."""
    photo = b.trng is not None and tx.photo_paths()
    for r in lay.rooms:
        clear = []
        for axis, c, a0, a1 in r.doors:
            if axis == "x":
                clear.append((a0 - 0.2, a1 + 0.2, c - 1.2, c + 1.2))
            else:
                clear.append((c - 1.2, c + 1.2, a0 - 0.2, a1 + 0.2))
        tops = _furnish(b, rng, r, mats.furniture, clear)
        _paintings(b, rng, r)
        if photo:
            _clutter(b, b.trng, tops)
            _paintings(b, b.trng, r, gap=0.018)
            _wall_decor(b, b.trng, r)
    if photo:
        corridor = Room("corridor", 0.0, lay.L, 0.0, lay.Wc,
                        doors=[d for r in lay.rooms for d in r.doors if d[0] == "x"])
        _paintings(b, b.trng, corridor, gap=0.018)
        _wall_decor(b, b.trng, corridor)


def _scene(b: _Builder, lay: _Layout, textures: str) -> dict:
    """The built mesh as ``build_apartment`` returns it."""
    return {
        "vertices": np.asarray(b.vertices, dtype=np.float64),
        "triangles": np.asarray(b.triangles, dtype=np.int64),
        "triangle_uvs": np.asarray(b.uvs, dtype=np.float32),
        "triangle_material": np.asarray(b.mats, dtype=np.int32),
        "textures": b.textures,
        "meta": {"rooms": [{"name": r.name, "bounds": [r.x0, r.x1, r.y0, r.y1],
                            "doors": [list(d) for d in r.doors]} for r in lay.rooms],
                 "corridor": [0.0, lay.L, 0.0, lay.Wc], "wall_height": WALL_H, "floor_z": 0.0, "textures": textures,
                 "photos": [p.rsplit("site-packages/", 1)[-1] for p in tx.photo_paths()] if b.trng is not None
                 else []},
    }


def build_apartment(seed: int, textures: str = "photo") -> dict:
    """Build the apartment for ``seed``: a dict with vertices, triangles, triangle_uvs, triangle_material,
    textures and meta (rooms, doorways, photos used). Deterministic in ``seed`` (and the installed photos).

    The steps draw from the layout stream in a fixed order (plan, materials, doorways, partitions, furniture), and
    the wall faces, clutter and extra pictures from the photo stream, so that either look gives the same layout."""
    from iglnav_geo.errors import ConfigError

    if textures not in ("photo", "procedural"):
        raise ConfigError(f"unknown apartment textures '{textures}'", "textures", "photo or procedural")
    rng = np.random.default_rng(int(seed))
    b = _Builder(trng=np.random.default_rng([int(seed), 1]) if textures == "photo" else None)
    lay = _plan(rng)
    mats = _shared_materials(b, rng)
    _room_materials(b, rng, lay.rooms, mats)
    face = _WallFaces(b, lay.rooms)
    _corridor_doors(rng, lay)
    _corridor_walls(b, lay, mats, face)
    _partitions(b, rng, lay, mats, face)
    _outer_walls(b, lay, mats, face)
    _floors_and_ceiling(b, lay, mats)
    _furniture_and_pictures(b, rng, lay, mats)
    return _scene(b, lay, textures)

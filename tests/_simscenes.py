"""Hand-made scenes with known geometry for the simulator tests (not a test module)."""
from __future__ import annotations

import numpy as np

from iglnav_geo.sim.scenes import Scene


def box_room(L: float = 4.0, W: float = 4.0, H: float = 2.5, inner_wall: bool = False, floor: bool = True,
             colors: bool = True) -> Scene:
    """A closed room [0, L] x [0, W] x [0, H] (single-sided faces); optionally a wall at x = L/2 from y = 0 to
    0.75 W (thin, two-sided) so that the way from one side to the other goes around its end."""
    V, F = [], []

    def quad(p):
        b = len(V)
        V.extend(p)
        F.extend([[b, b + 1, b + 2], [b, b + 2, b + 3]])

    if floor:
        quad([(0, 0, 0), (L, 0, 0), (L, W, 0), (0, W, 0)])
    quad([(0, 0, H), (0, W, H), (L, W, H), (L, 0, H)])
    quad([(0, 0, 0), (0, 0, H), (L, 0, H), (L, 0, 0)])
    quad([(0, W, 0), (L, W, 0), (L, W, H), (0, W, H)])
    quad([(0, 0, 0), (0, W, 0), (0, W, H), (0, 0, H)])
    quad([(L, 0, 0), (L, 0, H), (L, W, H), (L, W, 0)])
    if inner_wall:
        x = L / 2
        quad([(x, 0, 0), (x, 0.75 * W, 0), (x, 0.75 * W, H), (x, 0, H)])
    V = np.array(V, dtype=np.float64)
    vc = None
    if colors:
        rng = np.random.default_rng(0)
        vc = rng.uniform(0.2, 0.9, size=(len(V), 3)).astype(np.float32)
    return Scene(name="box_room", vertices=V, triangles=np.array(F), vertex_colors=vc, meta={"source": "test"})

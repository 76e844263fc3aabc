"""The fine stage's render input (as_render_gaussians): SH bands that are zero for every Gaussian are dropped
(a PLY pads degree-0 colour to degree 3) and the render stays the same."""
from __future__ import annotations

import math

import numpy as np
import torch

from _synthetic_room import corner_room, looking_into
from iglnav_geo.geometry.camera import Camera
from iglnav_geo.localize.views import as_render_gaussians, render_view, sh_bands_used


def test_sh_bands_used_counts_up_to_the_highest_non_zero_band():
    sh = torch.zeros(5, 16, 3)
    assert sh_bands_used(sh) == 1
    sh[2, 0, 1] = 0.3
    assert sh_bands_used(sh) == 1
    for c, want in ((1, 4), (3, 4), (4, 9), (8, 9), (9, 16), (15, 16)):
        s = sh.clone()
        s[4, c, 2] = -0.01
        assert sh_bands_used(s) == want, c
    assert sh_bands_used(torch.zeros(0, 16, 3)) == 16 and sh_bands_used(torch.zeros(3, 1, 3)) == 1


def test_zero_padded_sh_renders_the_same_with_fewer_bands():
    g = as_render_gaussians(corner_room(0))
    cam = Camera.from_hfov(160, 120, math.radians(70))
    T = looking_into()
    k = g.sh.shape[1]
    padded = type(g)(**{**vars(g), "sh": torch.cat([g.sh, torch.zeros(len(g.means), 16 - k, 3)], 1)})
    trimmed = as_render_gaussians(padded)
    assert trimmed.sh.shape[1] == k and torch.equal(trimmed.sh, g.sh)
    a, b = render_view(padded, cam, T), render_view(trimmed, cam, T)
    assert a[0].mean() > 10 and a[2].mean() > 0.5          # the view sees the room
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    # a band in use stays
    used = type(g)(**{**vars(padded), "sh": padded.sh.clone()})
    used.sh[0, 5, 0] = 0.2
    assert as_render_gaussians(used).sh.shape[1] == 9

"""igl with a goal photo that has depth (``depth_visits``): the depth search's best candidates, by the search's
own rank (its verification), are visited in turn best first as goal camera poses (the visit budget, a look at
their yaw, the give-up), instead of the S_a z-score rule; frontier keeps the sigma_a rule."""
from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np

from test_nav_view import _agent as view_agent

from iglnav_geo.navigate.igl import IglAgent, Phase, make_frontier
from iglnav_geo.sim.protocols import get_protocol

PROTO = get_protocol("freeview-narrow")
DEPTH = np.ones((8, 8), np.float32)


def _depth_result(cands, peak=(6, 6)):
    """A depth search's answer: candidates ``(x, y, yaw)`` best first (its verification's rank); S_a on a 10 x 10
    grid of 1 m cells peaks at ``peak`` (a z-score over sigma_a there, ~0 elsewhere)."""
    cs = [SimpleNamespace(x=x, y=y, z=1.2, yaw=yaw, pitch=0.0, score=1.0 - 0.1 * i, T_world_cam=np.eye(4))
          for i, (x, y, yaw) in enumerate(cands)]
    sa = np.full((10, 10), 0.2)
    sa[peak] = 1.0
    return SimpleNamespace(bev_score=sa, candidates=cs, T_align=np.eye(4), bev_origin=np.zeros(3),
                           cell_size=1.0, info={"goal_kind": "depth"})


# rank 0 sits on a low S_a cell; the third on S_a's peak (z ~ 9.9, the one sigma_a would take)
CANDS = [(2.5, 1.5, 0.0), (4.5, 4.5, math.pi / 2), (6.5, 6.5, 0.0), (8.5, 1.5, 0.0)]


def _agent(cands, factory=IglAgent, depth=DEPTH, **options):
    return view_agent(cands, factory, depth, result=_depth_result, **{"depth_visits": True, **options})


def test_with_goal_depth_igl_visits_the_depth_search_best_first_by_its_rank():
    a = _agent(CANDS, view_visits=3)
    assert a.ranked_mode and not a.view_mode
    a._search(0.0)
    assert a.calls == [None]                               # the depth search, not the view search
    assert a.target.source == "view" and np.allclose(a.target.xy, [2.5, 1.5]) and a.target.rank == 0
    assert [tuple(t.xy) for t in a.search.visit_pool] == [(4.5, 4.5), (6.5, 6.5)]
    assert a.navigator.frontier_prior.tolist() == [list(c[:2]) for c in CANDS]
    off = _agent(CANDS, depth_visits=False)               # the sigma_a rule: the S_a peak, a "coarse" target
    off._search(0.0)
    assert not off.ranked_mode and off.target.source == "coarse" and np.allclose(off.target.xy, [6.5, 6.5])
    assert off.search.visit_pool == []
    f = _agent(CANDS, factory=make_frontier)               # the baseline keeps the sigma_a rule
    f._search(0.0)
    assert not f.ranked_mode and f.target.source == "coarse" and np.allclose(f.target.xy, [6.5, 6.5])
    nd = _agent(CANDS, depth=None)                         # no goal depth: not ranked (the view search's way)
    assert not nd.ranked_mode and not nd.search.ranked
    assert not _agent(CANDS, factory=lambda p, **o: IglAgent(p, obs_pnp=False)).ranked_mode  # off by default


def test_a_depth_candidate_visit_goes_on_through_a_new_search_and_is_given_up_after_its_look():
    a = _agent(CANDS, view_visits=2, view_look_steps=4)
    a._search(0.0)
    first = a.target
    a.steps += 20
    a._search(0.0)                                         # a new search while visiting: the visit goes on
    assert a.target is first and np.allclose(a.search.visit_pool[0].xy, [2.5, 1.5])
    nav = a.navigator
    nav.answer, nav.yaw = "arrived", 0.0
    for _ in range(4):
        assert a.decide(nav)[0] is Phase.LOOK_AROUND
        a.steps += 1
    assert a.decide(nav) == (Phase.EXPLORE, "move_forward")
    assert nav.given_up == [((2.5, 1.5), "not_confirmed")] and a.target is None
    a._stopper_at_agent = lambda frame, floor_z: None
    IglAgent._sense(a, SimpleNamespace(), 0.0)             # the next: the rank-1 candidate (rank 0 given up)
    assert np.allclose(a.target.xy, [4.5, 4.5]) and a.target.source == "view"


def test_a_depth_candidate_not_reached_within_its_visit_budget_is_given_up():
    """2.5, 1.5 from the origin: 2.92 m straight line, 1.5 x 11.66 forward steps + 20 = 37 steps."""
    a = _agent(CANDS, view_visits=1)
    a._search(0.0)
    nav = a.navigator
    assert a.decide(nav) == (Phase.APPROACH_CANDIDATE, "move_forward") and a.target_budget[2] == 37
    a.steps += 38
    assert a.decide(nav) == (Phase.EXPLORE, "move_forward")
    assert nav.given_up == [((2.5, 1.5), "visit_budget")]

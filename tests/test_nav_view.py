"""igl with a goal photo without depth: the coarse view search steers it (its candidates visited in turn, best
first, each with a visit budget and a short look at its yaw, then given up), and the checks before STOP at a
tentative or a weak fix (a survivor of its look-around is confirmed; a weak fix is checked again at its spot)."""
from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np

from iglnav_geo.navigate.igl import IglAgent, Phase, make_frontier
from iglnav_geo.navigate.targets import FixCheck, GoalFix
from iglnav_geo.sim.protocols import get_protocol

PROTO = get_protocol("freeview-wide")


class Nav:
    """The navigator as the agent sees it: straight-line paths, ``answer`` for every step_towards, a record of
    the given-up spots (blocked for goals within 0.3 m)."""

    def __init__(self, answer="move_forward"):
        self.answer, self.xy, self.yaw = answer, np.zeros(2), 0.0
        self.exhausted, self.queue, self.frontier_prior = False, [], None
        self.frontier_prior_weight = 1.0
        self.config = SimpleNamespace(planner=SimpleNamespace(arrive_m=0.3))
        self.given_up, self.calls = [], []

    def step_towards(self, xy, kind, arrive_m=None):
        self.calls.append((kind, tuple(np.round(np.asarray(xy, float), 2))))
        return self.answer

    def emit(self, action):
        return action

    def explore(self):
        self.calls.append(("frontier", None))
        return "move_forward"

    def give_up(self, xy, why):
        self.given_up.append((tuple(np.round(np.asarray(xy, float), 2)), why))

    def is_blocked(self, xy, goals_only=False):
        return any(np.linalg.norm(np.asarray(xy) - np.array(g)) < 0.3 for g, _ in self.given_up)

    def path_length_m(self, xy):
        return float(np.linalg.norm(np.asarray(xy, float) - self.xy))

    def nearest_of(self, pts):
        return int(np.argmin(np.linalg.norm(np.asarray(pts) - self.xy, axis=1))) if len(pts) else None


def _view_result(cands):
    """A view search's answer: candidates ``(x, y, yaw, score)`` best first."""
    cs = [SimpleNamespace(x=x, y=y, z=1.2, yaw=yaw, pitch=0.0, score=s, T_world_cam=np.eye(4))
          for x, y, yaw, s in cands]
    return SimpleNamespace(bev_score=np.full((10, 10), 0.5), candidates=cs, T_align=np.eye(4),
                           bev_origin=np.zeros(3), cell_size=1.0, info={"goal_kind": "view"})


class FakeMap:
    def __init__(self, n=1000):
        self.n = n
        self.gaussians_calls = 0

    def __len__(self):
        return self.n

    def embedding(self):
        return {}

    def integrate(self, frame):
        pass

    def gaussians(self):
        self.gaussians_calls += 1
        return "G"


def _agent(cands, factory=IglAgent, depth=None, result=None, **options):
    """An agent whose coarse search answers ``result(cands)`` (default: a view search's answer), on a fake map."""
    result = result or _view_result
    a = factory(PROTO, obs_pnp=False, **options)
    a.reset(SimpleNamespace(rgb=np.zeros((8, 8, 3), np.uint8), depth=depth, camera=None, episode_id="0"))
    a.calls = []

    def search(emb, goal, gaussians=None):
        a.calls.append(gaussians)
        return result(cands)

    a.search._coarse = SimpleNamespace(search=search)
    a.map = FakeMap()
    a.navigator = Nav()
    a.steps = 40
    return a


CANDS = [(4.0, 0.0, 0.0, 0.8), (1.0, 1.0, math.pi / 2, 0.7), (6.0, 6.0, 0.0, 0.6), (2.0, 2.0, 0.0, 0.5)]


def test_only_igl_without_goal_depth_hands_the_map_gaussians_to_the_search():
    a = _agent(CANDS)
    a._search(0.0)
    assert a.calls == [a.map.gaussians] and a.view_searches == [(40, 1000)]
    f = _agent(CANDS, factory=make_frontier)
    f._search(0.0)
    assert f.calls == [None] and not f.view_mode           # the baseline's search is unchanged
    d = _agent(CANDS, depth=np.ones((8, 8), np.float32))
    d._search(0.0)
    assert d.calls == [None] and not d.view_mode           # a goal with depth: the depth search
    off = _agent(CANDS, coarse_view=False)
    off._search(0.0)
    assert off.calls == [None]


def test_view_candidates_are_visited_best_first_within_view_visits_and_min_score():
    """The best candidate is the target although another is nearer; the pool holds the next best up to
    view_visits that score at least view_min_score; those of the best few scoring view_min_score lean
    exploration (view_prior_gate; off: all of them)."""
    a = _agent(CANDS, view_visits=3, view_min_score=0.65)
    a.navigator.xy = np.array([1.0, 0.5])                  # nearest to the second best
    a._search(0.0)
    assert a.target.source == "view" and np.allclose(a.target.xy, [4.0, 0.0]) and a.target.z == 0.8
    assert [tuple(t.xy) for t in a.search.visit_pool] == [(1.0, 1.0)]   # the third scores under 0.65
    assert a.navigator.frontier_prior.tolist() == [[4.0, 0.0], [1.0, 1.0]]
    assert np.allclose(a.best_guess, [4.0, 0.0])
    b = _agent(CANDS, view_visits=3, view_min_score=None)
    b._search(0.0)
    assert [tuple(t.xy) for t in b.search.visit_pool] == [(1.0, 1.0), (6.0, 6.0)]
    assert len(b.navigator.frontier_prior) == 4            # no score floor: all of them lean
    g = _agent(CANDS, view_min_score=0.65, view_prior_gate=False)
    g._search(0.0)
    assert g.navigator.frontier_prior.tolist() == [[4.0, 0.0], [1.0, 1.0], [6.0, 6.0], [2.0, 2.0]]


def test_no_view_candidate_over_the_score_floor_clears_the_frontier_prior():
    """Every candidate under view_min_score: nothing is visited and nothing leans exploration (a prior left
    from an earlier search is dropped), so the agent explores as match-only does."""
    a = _agent(CANDS, view_min_score=0.9)
    a.navigator.frontier_prior = np.array([[9.0, 9.0]])
    a._search(0.0)
    assert a.navigator.frontier_prior is None and a.target is None and a.search.visit_pool == []
    assert np.allclose(a.best_guess, [4.0, 0.0])           # still the endgame's answer


def test_a_visit_under_way_is_kept_by_a_new_search_and_given_up_spots_are_skipped():
    a = _agent(CANDS, view_visits=2)
    a._search(0.0)
    first = a.target
    a.search._coarse = SimpleNamespace(search=lambda emb, goal, gaussians=None: _view_result(
        [(7.0, 7.0, 0.0, 0.9)] + CANDS))
    a._search(0.0)
    assert a.target is first and np.allclose(a.search.visit_pool[0].xy, [7.0, 7.0])
    a.navigator.give_up(np.array([7.0, 7.0]), "not_confirmed")
    assert np.allclose(a.search.next_visit(a.navigator, a.steps).xy, [4.0, 0.0])  # 7,7 given up


def test_a_wrong_view_candidate_is_looked_at_briefly_then_given_up_for_the_next():
    """Arrived: face the candidate's yaw, look a little aside for view_look_steps, then give it up; the next
    candidate of the pool becomes the target at the next sensing step."""
    a = _agent(CANDS, view_visits=2, view_look_steps=4)
    a._search(0.0)
    nav = a.navigator
    nav.answer = "arrived"
    nav.yaw = -math.pi / 2                                 # facing away from the candidate's yaw 0
    assert a.decide(nav) == (Phase.LOOK_AROUND, "turn_left") and a.look_since is None
    nav.yaw = 0.0
    actions = []
    for _ in range(4):
        phase, act = a.decide(nav)
        assert phase is Phase.LOOK_AROUND
        actions.append(act)
        a.steps += 1
    assert actions == ["turn_left", "turn_left", "turn_right", "turn_right"]
    assert a.decide(nav) == (Phase.EXPLORE, "move_forward")
    assert nav.given_up == [((4.0, 0.0), "not_confirmed")] and a.target is None
    a._stopper_at_agent = lambda frame, floor_z: None      # the sensing step, without its renders
    IglAgent._sense(a, SimpleNamespace(), 0.0)
    assert np.allclose(a.target.xy, [1.0, 1.0]) and a.target.source == "view"


def test_a_view_candidate_not_reached_within_its_visit_budget_is_given_up():
    """Budget: visit_budget x the path length in forward steps + visit_budget_steps (4 m, 0.25 m steps:
    1.5 x 16 + 20 = 44 steps); one step more and the candidate is given up, exploration goes on."""
    a = _agent(CANDS, view_visits=1)
    a._search(0.0)
    nav = a.navigator
    assert a.decide(nav) == (Phase.APPROACH_CANDIDATE, "move_forward")
    assert a.target_budget[2] == 44
    a.steps += 44
    assert a.decide(nav) == (Phase.APPROACH_CANDIDATE, "move_forward")
    a.steps += 1
    assert a.decide(nav) == (Phase.EXPLORE, "move_forward")
    assert nav.given_up == [((4.0, 0.0), "visit_budget")] and a.target is None


def test_the_view_search_runs_again_only_once_the_map_has_grown():
    a = _agent(CANDS, coarse_every=20, view_growth=0.25)
    a.navigator.queue = []
    a._search(0.0)
    a.fix, a.steps = None, 60
    a.map.n = 1200
    assert not a._search_due()                             # 20% more Gaussians: not yet
    a.map.n = 1250
    assert a._search_due()
    a.steps = 61
    assert not a._search_due()                             # and only at the coarse_every rate
    b = _agent(CANDS, coarse_view=False)
    b.navigator.queue = []
    b._search(0.0)
    b.steps = 60
    assert b._search_due()                                 # the frustum search: every coarse_every steps


def _fix(confirmed, ncc):
    T = np.eye(4)
    T[:3, 2] = [1.0, 0.0, 0.0]
    T[:2, 3] = [0.2, 0.0]
    return GoalFix(T, "observation", 0, confirmed=confirmed, ncc=ncc, inliers=25)


def test_a_tentative_fix_that_survives_its_look_around_is_confirmed_and_stops():
    a = _agent(CANDS, confirm_steps=12, confirm_survivors=True)
    a.target = None
    checks = []
    a.estimator.check = lambda T, source, step: checks.append(source) or FixCheck(True, 0.7)
    a._set_fix(_fix(False, 0.5))
    nav = a.navigator
    nav.answer = "arrived"
    a.verify_since = a.steps - 12
    assert a.decide(nav) == (Phase.STOP, "stop")
    assert checks == ["survivor"] and a.fix.confirmed and a.fix.ncc == 0.7
    for chk in (FixCheck(False, 0.1), FixCheck(True, 0.45)):  # refused, or kept under goal_stop_min_ncc 0.6
        b = _agent(CANDS, confirm_steps=12, confirm_survivors=True)
        b.estimator.check = lambda T, source, step: chk
        b._set_fix(_fix(False, 0.5))
        b.navigator.answer = "arrived"
        b.verify_since = b.steps - 12
        assert b.decide(b.navigator)[0] is not Phase.STOP              # not confirmed there: given up
        assert b.fix is None and np.allclose(b.fallback_xy, [0.2, 0.0])
        assert b.navigator.given_up == [((0.2, 0.0), "not_confirmed")]


def test_a_weak_confirmed_fix_is_checked_again_at_its_spot_before_stop():
    a = _agent(CANDS)
    checks = []
    a.estimator.check = lambda T, source, step: checks.append(source) or FixCheck(True, 0.8)
    a._set_fix(_fix(True, 0.45))                          # confirmed, NCC under goal_stop_min_ncc 0.6
    nav = a.navigator
    nav.answer = "arrived"
    assert a.decide(nav) == (Phase.STOP, "stop") and checks == ["recheck"] and a.fix.ncc == 0.8
    b = _agent(CANDS)
    b.estimator.check = lambda T, source, step: FixCheck(False, 0.2)
    b._set_fix(_fix(True, 0.45))
    b.navigator.answer = "arrived"
    assert b.decide(b.navigator)[0] is not Phase.STOP and b.fix is None
    assert b.navigator.given_up == [((0.2, 0.0), "recheck")] and b.rejected[-1]["why"] == "recheck"
    c = _agent(CANDS)
    c.estimator.check = lambda T, source, step: (_ for _ in ()).throw(AssertionError("no check"))
    c._set_fix(_fix(True, 0.9))                           # a strong fix stops without another check
    c.navigator.xy = np.array([0.1, 0.0])
    assert c.decide(c.navigator) == (Phase.STOP, "stop")

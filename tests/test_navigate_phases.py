"""The IGL agents' phase machine (``ExploreAgent.decide``): one test per transition, on a scripted navigator (its
``step_towards`` answers what the test says; straight-line path lengths)."""
from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from iglnav_geo.navigate.igl import IglAgent, Phase, make_explore, make_frontier
from iglnav_geo.navigate.targets import GoalFix, Target
from iglnav_geo.sim.protocols import get_protocol


class ScriptedNav:
    """The navigator as the phase machine sees it: ``answers[kind]`` is what step_towards returns for a target
    kind (default "move_forward"); every call is recorded."""

    def __init__(self, answers=None, xy=(0.0, 0.0), yaw=0.0, exhausted=False):
        self.answers = dict(answers or {})
        self.xy, self.yaw, self.exhausted = np.array(xy, float), float(yaw), exhausted
        self.config = SimpleNamespace(planner=SimpleNamespace(arrive_m=0.3))
        self.calls, self.given_up = [], []

    def step_towards(self, xy, kind, arrive_m=None):
        self.calls.append((kind, tuple(np.round(np.asarray(xy, float), 3))))
        return self.answers.get(kind, "move_forward")

    def emit(self, action):
        return action

    def give_up(self, xy, why):
        self.given_up.append((tuple(np.round(np.asarray(xy, float), 3)), why))

    def path_length_m(self, xy):
        return float(np.linalg.norm(np.asarray(xy, float) - self.xy))

    def explore(self):
        self.calls.append(("frontier", None))
        return "move_forward"


PROTO = get_protocol("freeview-wide")


def _goal():
    return SimpleNamespace(rgb=np.zeros((8, 8, 3), np.uint8), camera=None, episode_id="0")


def _agent(factory=IglAgent, **options):
    a = factory(PROTO, obs_pnp=False, **options)
    a.reset(_goal())
    a.steps = 10
    return a


def _fix(x=0.5, y=0.0, confirmed=True, ncc=0.9, yaw=0.0):
    T = np.eye(4)
    T[:3, 2] = [math.cos(yaw), math.sin(yaw), 0.0]  # optical axis in the ground plane
    T[:2, 3] = [x, y]
    return GoalFix(T, "observation", 0, confirmed=confirmed, ncc=ncc, inliers=40)


def _target(x=3.0, y=0.0, yaw=0.0):
    return Target(np.array([x, y]), yaw, 3.0, np.eye(4), 0)


def test_explore_to_stop_after_give_up_after_steps():
    a = _agent(make_explore, give_up_after=10)
    assert a.decide(ScriptedNav()) == (Phase.STOP, "stop")


def test_explore_to_stop_when_explored_with_no_answer():
    a = _agent(make_explore)
    assert a.decide(ScriptedNav(exhausted=True)) == (Phase.STOP, "stop")
    a = _agent(make_explore, stop_when_explored=False)
    assert a.decide(ScriptedNav(exhausted=True)) == (Phase.EXPLORE, "move_forward")


def test_explore_stays_explore_without_a_target():
    a = _agent()
    nav = ScriptedNav()
    assert a.decide(nav) == (Phase.EXPLORE, "move_forward") and nav.calls == [("frontier", None)]


def test_explore_to_approach_candidate_with_an_sa_target():
    a = _agent()
    a.target = _target()
    nav = ScriptedNav()
    assert a.decide(nav) == (Phase.APPROACH_CANDIDATE, "move_forward") and nav.calls == [("coarse", (3.0, 0.0))]


def test_approach_candidate_to_look_around_on_arrival():
    """Arrived: turn to the candidate's viewing yaw first, then look around (turn_left) for confirm_steps."""
    a = _agent()
    a.target = _target(yaw=math.pi / 2)
    nav = ScriptedNav({"coarse": "arrived"})
    assert a.decide(nav) == (Phase.LOOK_AROUND, "turn_left") and a.look_since is None  # turning to its yaw
    nav.yaw = math.pi / 2
    assert a.decide(nav) == (Phase.LOOK_AROUND, "turn_left") and a.look_since == 10


def test_look_around_to_explore_when_not_confirmed():
    a = _agent(confirm_steps=12)
    a.target = _target()
    nav = ScriptedNav({"coarse": "arrived"})
    a.look_since = 10 - 11
    assert a.decide(nav) == (Phase.LOOK_AROUND, "turn_left")
    a.look_since = 10 - 12
    assert a.decide(nav) == (Phase.EXPLORE, "move_forward")
    assert nav.given_up == [((3.0, 0.0), "not_confirmed")] and a.target is None and a.look_since is None


def test_look_around_to_stop_in_the_endgame():
    a = _agent()
    a.target, a.in_endgame = _target(), True
    assert a.decide(ScriptedNav({"coarse": "arrived"})) == (Phase.STOP, "stop")


def test_frontier_stops_on_arrival_at_its_candidate():
    a = _agent(make_frontier)
    a.target = _target()
    assert a.decide(ScriptedNav({"coarse": "arrived"})) == (Phase.STOP, "stop")


def test_an_unreachable_candidate_is_dropped_for_exploration():
    a = _agent()
    a.target = _target()
    nav = ScriptedNav({"coarse": "unreachable"})
    assert a.decide(nav) == (Phase.EXPLORE, "move_forward") and a.target is None


def test_explore_to_approach_goal_with_a_fix():
    """A fix wins over an S_a target (the goal first)."""
    a = _agent()
    a._set_fix(_fix(x=2.0))
    a.target = _target()
    nav = ScriptedNav()
    assert a.decide(nav) == (Phase.APPROACH_GOAL, "move_forward") and nav.calls == [("goal", (2.0, 0.0))]


def test_approach_goal_to_stop_at_a_confirmed_fix():
    a = _agent()
    a._set_fix(_fix(x=0.5))                    # 0.5 m: within 0.8 of the 1 m success distance
    nav = ScriptedNav()
    assert a.decide(nav) == (Phase.STOP, "stop") and nav.calls == []
    a._set_fix(_fix(x=0.9))
    assert a.decide(ScriptedNav({"goal": "arrived"})) == (Phase.STOP, "stop")  # the planner's arrival


def test_approach_goal_to_verify_at_a_tentative_fix():
    """Arrived at a tentative fix: face the goal's yaw, then look a little aside for confirm_steps."""
    a = _agent()
    a._set_fix(_fix(x=0.2, confirmed=False, yaw=-math.pi / 2))
    nav = ScriptedNav({"goal": "arrived"})
    assert a.decide(nav) == (Phase.VERIFY, "turn_right") and a.verify_since is None
    nav.yaw = -math.pi / 2
    assert a.decide(nav) == (Phase.VERIFY, "turn_left") and a.verify_since == 10


def test_verify_to_stop_once_confirmed():
    a = _agent()
    a._set_fix(_fix(x=0.2, confirmed=False))
    nav = ScriptedNav({"goal": "arrived"})
    assert a.decide(nav)[0] is Phase.VERIFY
    a.fix.confirmed = True                     # the stopper fired at the fix's own pose
    assert a.decide(nav) == (Phase.STOP, "stop")


def test_verify_to_explore_keeps_the_fix_as_the_endgame_answer():
    a = _agent(confirm_steps=12, confirm_survivors=False)
    a._set_fix(_fix(x=0.2, confirmed=False))
    nav = ScriptedNav({"goal": "arrived"})
    a.verify_since = 10 - 12
    assert a.decide(nav) == (Phase.EXPLORE, "move_forward")
    assert a.fix is None and a.goal_T is not None and np.allclose(a.fallback_xy, [0.2, 0.0])
    assert nav.given_up == [((0.2, 0.0), "not_confirmed")] and a.rejected[0]["source"] == "observation"


def test_an_unreachable_goal_fix_is_dropped():
    a = _agent()
    a._set_fix(_fix(x=4.0))
    nav = ScriptedNav({"goal": "unreachable"})
    assert a.decide(nav) == (Phase.EXPLORE, "move_forward") and a.fix is None and a.fallback_xy is None


def test_explore_to_endgame_to_stop():
    """Out of time: to the best coarse candidate (a tentative fix first), STOP on arrival; an unreachable answer
    is dropped for the next."""
    a = _agent()
    a.search.best_guess, a.in_endgame = np.array([2.0, 1.0]), True
    nav = ScriptedNav()
    assert a.decide(nav) == (Phase.ENDGAME, "move_forward") and nav.calls == [("endgame", (2.0, 1.0))]
    nav.answers["endgame"] = "arrived"
    assert a.decide(nav) == (Phase.STOP, "stop")
    a.fallback_xy = np.array([1.0, 1.0])
    nav = ScriptedNav({"endgame": "unreachable"})
    assert a.decide(nav) == (Phase.EXPLORE, "move_forward")
    assert a.fallback_xy is None and a.best_guess is not None  # the fallback went first; the guess is next


def test_the_endgame_starts_when_the_steps_left_reach_the_window():
    a = _agent(endgame_steps=30)
    a.search.best_guess = np.array([0.3, 0.0])
    a.steps = PROTO.max_steps - 31
    a.decide(ScriptedNav())
    assert not a.in_endgame
    a.steps = PROTO.max_steps - 30
    assert a.decide(ScriptedNav())[0] is Phase.ENDGAME and a.in_endgame


def test_phase_changes_are_logged_in_the_report():
    a = _agent()
    nav = ScriptedNav()
    a._decide(nav)
    a.target = _target()
    a._decide(nav)
    a._decide(nav)
    assert [p["phase"] for p in a.report()["phases"]] == ["explore", "approach_candidate"]
    assert a.phase is Phase.APPROACH_CANDIDATE


@pytest.mark.parametrize("factory", [make_explore, make_frontier, IglAgent])
def test_the_agents_are_their_own_classes(factory):
    """explore, frontier and igl are composed from the same parts: explore has no map, frontier no estimator."""
    a = _agent(factory)
    assert (a.map is None) == (factory is make_explore)
    assert (a.estimator is None) == (factory is not IglAgent)

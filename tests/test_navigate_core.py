"""Navigator pieces: frontiers on a known grid, the FMM planner through a synthetic maze, occupancy from depth."""
import math

import numpy as np
import pytest

from iglnav_geo.navigate.frontiers import find_frontiers, frontier_mask
from iglnav_geo.navigate.occupancy import OccupancyConfig, OccupancyMap
from iglnav_geo.navigate.planner import FMMPlanner, PlannerConfig, plan_grid


def test_frontiers_on_a_known_grid():
    explored = np.zeros((20, 30), bool)
    explored[5:15, 5:20] = True          # a 10 x 15 explored room
    occupied = np.zeros_like(explored)
    occupied[5:15, 5] = True             # its west side is a wall
    occupied[5, 5:20] = True             # north side wall
    m = frontier_mask(explored, occupied)
    expect = np.zeros_like(explored)
    expect[14, 6:20] = True              # south row (free, touches unexplored row 15)
    expect[6:15, 19] = True              # east column
    assert np.array_equal(m, expect)
    fr = find_frontiers(explored, occupied, min_cells=3)
    assert len(fr) == 1 and fr[0].size == int(expect.sum())
    # a wall cutting the south frontier splits it in two clusters; tiny ones are dropped
    occupied[14, 10] = True
    occupied[6:15, 19] = True
    fr = find_frontiers(explored, occupied, min_cells=3)
    assert sorted(f.size for f in fr) == [4, 8]
    assert len(find_frontiers(explored, occupied, min_cells=5)) == 1
    blocked = np.zeros_like(explored)
    blocked[14, 11:19] = True
    assert len(find_frontiers(explored, occupied, min_cells=3, blocked=blocked)) == 1


def _maze_map():
    """A 6 x 6 m maze on a 0.05 m occupancy map: outer walls and two staggered inner walls with gaps at
    opposite ends, so the path from the south-west to the north-west corner snakes (geodesic >> Euclidean)."""
    occ = OccupancyMap(OccupancyConfig(cell_m=0.05, size_m=8.0, min_hits=1))
    occ.origin = np.array([-1.0, -1.0])
    occ.floor_z = 0.0
    walls = np.zeros(occ.shape, bool)

    def box(x0, x1, y0, y1):
        i0, j0 = occ.world_to_cell(np.array([x0, y0]))
        i1, j1 = occ.world_to_cell(np.array([x1, y1]))
        walls[i0:i1 + 1, j0:j1 + 1] = True

    box(0, 6, 0, 0.1), box(0, 6, 5.9, 6), box(0, 0.1, 0, 6), box(5.9, 6, 0, 6)
    box(0, 4.8, 1.95, 2.05)              # gap at the east end
    box(1.2, 6, 3.95, 4.05)              # gap at the west end
    occ.hits[walls] = 5
    occ.explored[:] = True
    return occ, walls


def test_planner_reaches_a_goal_in_a_synthetic_maze():
    occ, walls = _maze_map()
    cfg = PlannerConfig(inflate_m=0.2)
    grid = plan_grid(occ, cfg, include_xy=np.array([[0.5, 0.5]]))
    planner = FMMPlanner(grid, cfg)
    start, goal = np.array([0.6, 0.6]), np.array([0.6, 5.2])
    field_ = planner.distance_field(goal)
    geo = float(field_.at(start))
    assert geo > 2.0 * np.linalg.norm(goal - start)  # it really snakes
    xy, yaw = start.copy(), 0.0
    turn, fwd = math.radians(15), 0.25
    path = 0.0
    for step in range(400):
        a, info = planner.next_action(xy, yaw, goal, turn, field_=field_)
        if a == "arrived":
            break
        assert a in ("move_forward", "turn_left", "turn_right"), a
        if a == "move_forward":
            nxt = xy + fwd * np.array([math.cos(yaw), math.sin(yaw)])
            # the true maze with the agent's radius (0.1 m): the planner must never drive into a wall
            for t in np.linspace(0, 1, 6):
                p = xy + t * (nxt - xy)
                ij = occ.world_to_cell(p)
                r = 2  # cells = 0.1 m
                assert not walls[ij[0] - r:ij[0] + r + 1, ij[1] - r:ij[1] + r + 1].any(), f"hit a wall at {p}"
            path += fwd
            xy = nxt
        else:
            yaw += turn if a == "turn_left" else -turn
    assert a == "arrived", f"not arrived after {step} steps, at {xy}"
    assert np.linalg.norm(xy - goal) < 0.35
    assert path < 1.3 * geo  # close to the geodesic


def test_planner_reports_an_unreachable_target():
    occ, walls = _maze_map()
    cfg = PlannerConfig()
    grid = plan_grid(occ, cfg, include_xy=np.array([[0.5, 0.5]]))
    a, _ = FMMPlanner(grid, cfg).next_action(np.array([0.6, 0.6]), 0.0, np.array([7.5, 7.5]), math.radians(15))
    assert a == "unreachable"


def test_occupancy_from_posed_depth():
    """A camera 1.25 m up in front of a wall 3 m away: the wall's cells are occupied, the floor between is
    explored free, behind the wall stays unexplored."""
    from iglnav_geo.geometry.camera import Camera
    from iglnav_geo.sim.motion import camera_pose

    cam = Camera.from_hfov(160, 120, math.radians(90))
    T = camera_pose(np.array([0.0, 0.0, 0.0]), 0.0, 1.25)  # looking along +x
    vv, uu = np.mgrid[0:120, 0:160].astype(np.float64)
    rx = (uu - cam.cx) / cam.fx
    ry = (vv - cam.cy) / cam.fy
    dirs = np.stack([rx, ry, np.ones_like(rx)], -1) @ T[:3, :3].T  # world ray per pixel (z = 1 in camera)
    t_wall = 3.0 / dirs[..., 0]
    t_floor = np.where(dirs[..., 2] < -1e-9, -1.25 / np.minimum(dirs[..., 2], -1e-9), np.inf)
    depth = np.minimum(t_wall, t_floor).astype(np.float32)  # camera z of the hit = ray parameter (z_cam = 1)
    occ = OccupancyMap(OccupancyConfig(size_m=10.0, stride=2, max_range_m=6.0))
    occ.update(depth, cam, T)
    c = lambda x, y: tuple(occ.world_to_cell(np.array([x, y])))  # noqa: E731
    near = lambda x, y: occ.occupied[c(x, y)[0] - 1:c(x, y)[0] + 2, c(x, y)[1] - 1:c(x, y)[1] + 2].any()  # noqa
    assert near(3.0, 0.0) and near(3.0, 0.5) and near(3.0, -1.0)
    assert occ.free[c(1.5, 0.0)] and occ.free[c(2.5, 0.3)]
    assert not occ.explored[c(4.0, 0.0)] and not occ.explored[c(-2.0, 0.0)]
    assert not occ.occupied[c(1.5, 0.0)]


def _goal(proto):
    from iglnav_geo.navigate.agents import EpisodeGoal

    return EpisodeGoal(rgb=np.zeros((8, 8, 3), np.uint8), camera=None, protocol=proto)


def test_a_fully_explored_map_is_exhausted_after_one_turn_in_place():
    """No frontier left (the whole maze explored): explore() turns in place and, after a full turn (24 steps of
    15 deg), the navigator says the map is exhausted; igl then takes its endgame at once (STOP without a guess)."""
    from iglnav_geo.navigate.igl import make_explore
    from iglnav_geo.navigate.navigator import Navigator
    from iglnav_geo.sim.protocols import get_protocol

    proto = get_protocol("freeview-narrow")
    nav = Navigator(proto)
    nav.queue.clear()  # no initial look-around
    nav.occ, _ = _maze_map()
    nav.blocked = np.zeros(nav.occ.shape, bool)
    nav.xy, nav.yaw = np.array([0.5, 0.5]), 0.0
    turns = int(round(2 * math.pi / proto.turn_angle))
    for k in range(turns):
        assert not nav.exhausted
        assert nav.explore() == "turn_left"
    assert nav.exhausted
    agent = make_explore(proto)
    agent.reset(_goal(proto))                  # no fix, no target, no guess
    agent.steps = 100
    assert agent._decide(nav) == "stop"
    off = make_explore(proto, stop_when_explored=False)
    off.reset(_goal(proto))
    off.steps = 100
    assert off._decide(nav) == "turn_left"


def test_frontiers_left_but_unreachable_lead_to_escapes_then_to_the_endgame():
    """Frontiers are there but none is reachable (the agent pressed into an obstacle's margin): after each full turn
    in place explore() starts an escape (90 degrees, two steps forward); after ``unreachable_escapes`` of them and
    one more turn the map counts as explored, so igl's endgame starts instead of turning to the step limit (measured
    before: 416 turns in place in one benchmark episode)."""
    from iglnav_geo.navigate.navigator import Navigator, NavigatorConfig
    from iglnav_geo.sim.protocols import get_protocol

    proto = get_protocol("freeview-narrow")
    nav = Navigator(proto, NavigatorConfig(unreachable_escapes=2))
    nav.queue.clear()
    nav.occ, _ = _maze_map()
    nav.xy, nav.yaw = np.array([0.5, 0.5]), 0.0

    def none_reachable():
        nav.frontiers_left = True
        return None

    nav.nearest_frontier = none_reachable
    turns = int(round(2 * math.pi / proto.turn_angle))
    quarter = int(round((math.pi / 2) / proto.turn_angle))
    actions = [nav.explore() for _ in range(3 * turns + 2 * (quarter + 2))]
    kinds = [e["event"] for e in nav.events]
    assert kinds == ["escape_unreachable", "escape_unreachable", "frontiers_unreachable"]
    assert actions.count("move_forward") == 4 and "turn_right" in actions
    assert nav.exhausted
    nav.nearest_frontier = lambda: np.array([1.5, 0.5])  # a frontier reachable again: exploring goes on
    nav.step_towards = lambda xy, kind: "move_forward"
    assert nav.explore() == "move_forward" and not nav.exhausted


def test_an_explored_frontier_does_not_block_a_goal_found_next_to_it():
    """A frontier given up as explored blocks frontiers there, not a goal fix or a coarse target (a benchmark
    episode lost a 32-inlier goal fix 0.6 m from an explored frontier that way)."""
    from iglnav_geo.navigate.navigator import Navigator
    from iglnav_geo.sim.protocols import get_protocol

    nav = Navigator(get_protocol("freeview-narrow"))
    nav.occ, _ = _maze_map()
    nav.blocked = np.zeros(nav.occ.shape, bool)
    nav.blocked_goals = np.zeros(nav.occ.shape, bool)
    nav.target_kind = "frontier"
    nav.give_up(np.array([3.0, 3.0]), "explored")
    assert nav.is_blocked(np.array([3.2, 3.0])) and not nav.is_blocked(np.array([3.2, 3.0]), goals_only=True)
    nav.target_kind = "goal"
    nav.give_up(np.array([1.0, 1.0]), "not_confirmed")
    assert nav.is_blocked(np.array([1.1, 1.0]), goals_only=True)


def test_path_length_follows_the_maze_and_is_infinite_outside_it():
    from iglnav_geo.navigate.navigator import Navigator
    from iglnav_geo.sim.protocols import get_protocol

    nav = Navigator(get_protocol("freeview-narrow"))
    nav.occ, _ = _maze_map()
    nav.blocked = np.zeros(nav.occ.shape, bool)
    nav.xy, nav.yaw = np.array([0.6, 0.6]), 0.0
    goal = np.array([0.6, 5.2])
    d = nav.path_length_m(goal)
    assert 2.0 * np.linalg.norm(goal - nav.xy) < d < 20.0   # it snakes through both gaps (about 15 m)
    assert abs(nav.path_length_m(np.array([3.0, 0.6])) - 2.4) < 0.3  # a straight corridor
    assert nav.path_length_m(np.array([7.5, 7.5])) == math.inf


def test_the_endgame_starts_early_enough_to_reach_a_far_answer():
    """With a best coarse candidate far along the map the endgame starts when the steps left only just reach it
    (1.5 x its path in forward steps + 10, capped at 2 x endgame_steps), not at endgame_steps; once begun it
    goes on. Near candidates keep the plain endgame_steps window."""
    from iglnav_geo.navigate.igl import IglAgent
    from iglnav_geo.navigate.navigator import Navigator
    from iglnav_geo.sim.protocols import get_protocol

    proto = get_protocol("freeview-narrow")
    nav = Navigator(proto)
    nav.queue.clear()
    nav.occ, _ = _maze_map()
    nav.blocked = np.zeros(nav.occ.shape, bool)
    nav.blocked_goals = np.zeros(nav.occ.shape, bool)
    nav.xy, nav.yaw = np.array([3.0, 0.6]), 0.0
    agent = IglAgent(proto, obs_pnp=False, stop_when_explored=False, endgame_steps=30)
    agent.reset(_goal(proto))                  # no fix, no target, no fallback, not in the endgame
    agent.steps = 0
    agent.best_guess = np.array([3.0, 1.2])                      # 0.6 m away: 1.5 * 2.4 + 10 < 30
    assert agent._endgame_window(nav, 50) == 30
    agent.best_guess = np.array([0.6, 5.2])                      # about 15 m of path: capped at 60
    assert agent._endgame_window(nav, 200) == 30                 # not estimated while more than 60 are left
    agent.steps = proto.max_steps - 55
    assert agent._endgame_window(nav, 55) == 60
    agent._decide(nav)
    assert agent.in_endgame and nav.target_kind == "endgame"


def test_nearest_of_follows_the_maze_not_the_straight_line():
    """Of two points, the one behind a wall (0.9 m away in a straight line, about 8 m of path) loses to one 2.4 m
    down the open corridor; a point outside the map is never chosen, and none reachable gives None."""
    from iglnav_geo.navigate.navigator import Navigator
    from iglnav_geo.sim.protocols import get_protocol

    nav = Navigator(get_protocol("freeview-narrow"))
    nav.occ, _ = _maze_map()
    nav.blocked = np.zeros(nav.occ.shape, bool)
    nav.xy, nav.yaw = np.array([1.0, 1.5]), 0.0
    behind_wall, down_corridor, outside = [1.0, 2.4], [3.4, 1.5], [7.5, 7.5]
    assert nav.nearest_of(np.array([behind_wall, down_corridor])) == 1
    assert nav.nearest_of(np.array([outside, behind_wall])) == 1
    assert nav.nearest_of(np.array([outside])) is None
    assert nav.nearest_of(np.zeros((0, 2))) is None


def test_a_frontier_prior_pulls_exploration_towards_it():
    """Two frontiers of a corridor, one 1.5 m from the agent and one 4.5 m: the nearest wins without a prior
    (S_f); with prior points at the far one and a weight of 1 m of path per metre closer, the far one does; a
    prior with weight 0 changes nothing."""
    from iglnav_geo.navigate.navigator import Navigator
    from iglnav_geo.sim.protocols import get_protocol

    nav = Navigator(get_protocol("freeview-narrow"))
    occ = OccupancyMap(OccupancyConfig(cell_m=0.05, size_m=8.0, min_hits=1))
    occ.origin, occ.floor_z = np.array([-1.0, -1.0]), 0.0
    xs = np.arange(0.0, 6.0, 0.01)
    for y in np.arange(0.0, 1.0, 0.01):             # a 6 x 1 m corridor, open at both ends ...
        ij = occ.world_to_cell(np.stack([xs, np.full_like(xs, y)], 1))
        occ.explored[ij[:, 0], ij[:, 1]] = True
    for y in (0.0, 0.99):                           # ... walled along both sides
        ij = occ.world_to_cell(np.stack([xs, np.full_like(xs, y)], 1))
        occ.hits[ij[:, 0], ij[:, 1]] = 5
    nav.occ = occ
    nav.blocked = np.zeros(occ.shape, bool)
    nav.xy, nav.yaw = np.array([1.5, 0.5]), 0.0
    west = nav.nearest_frontier()
    assert west is not None and west[0] < 0.3
    nav.frontier_prior, nav.frontier_prior_weight = np.array([[5.0, 0.5], [5.5, 0.2]]), 1.0
    east = nav.nearest_frontier()
    assert east[0] > 5.7
    nav.frontier_prior_weight = 0.0
    assert np.allclose(nav.nearest_frontier(), west)


def test_a_confirmed_goal_is_reached_as_the_protocol_measures_success():
    """igl STOPs near a confirmed goal fix the fix check scored >= goal_stop_min_ncc, measured as the protocol
    measures success: free-view (euclidean_xy) within goal_stop_fraction 0.8 of the 1 m success distance in a
    straight line, also with a wall between (the path round it is metres); Habitat (geodesic) within
    goal_stop_fraction_geodesic 0.5 along the planner's path. A tentative fix there is walked on to (the
    planner's 0.3 m), and so are a weakly scored or unscored one and any with a fraction 0; the navigator's own
    arrive_m stays the planner's."""
    from iglnav_geo.errors import ConfigError
    from iglnav_geo.navigate.igl import IglAgent, IglConfig
    from iglnav_geo.navigate.navigator import Navigator
    from iglnav_geo.navigate.targets import GoalFix
    from iglnav_geo.sim.protocols import get_protocol

    free, hab = get_protocol("freeview-narrow"), get_protocol("habitat")
    assert free.success_distance_m == hab.success_distance_m == 1.0
    assert (free.success_metric, hab.success_metric) == ("euclidean_xy", "geodesic")

    def decide(confirmed: bool, ncc=0.8, goal=(3.75, 1.0), at=(3.0, 1.0), proto=free, **options):
        nav = Navigator(proto)
        nav.queue.clear()
        nav.occ, _ = _maze_map()
        nav.blocked = np.zeros(nav.occ.shape, bool)
        nav.blocked_goals = np.zeros(nav.occ.shape, bool)
        nav.xy, nav.yaw = np.array(at), 0.0               # the southern corridor, facing east
        agent = IglAgent(proto, obs_pnp=False, **options)
        agent.reset(_goal(proto))              # no target, no guess, not in the endgame
        agent.steps = 10
        T = np.eye(4)
        T[:2, 3] = goal
        agent._set_fix(GoalFix(T, "observation", 0, confirmed=confirmed, ncc=ncc))
        return agent._decide(nav), nav

    action, nav = decide(True)                                   # 0.75 m east, straight down the corridor
    assert action == "stop"
    assert nav.step_towards(np.array([3.75, 1.0]), "goal") == "move_forward"  # > the planner's 0.3 m
    assert decide(True, goal=(3.85, 1.0))[0] == "move_forward"   # 0.85 m: beyond 0.8
    # across the wall at y = 2 (the path goes round its east end, 4.8 m): the ground-plane distance is 0.75 m
    assert decide(True, at=(3.0, 1.6), goal=(3.0, 2.35))[0] == "stop"
    assert decide(True, at=(3.0, 1.6), goal=(3.0, 2.35), proto=hab)[0] != "stop"
    assert decide(True, proto=hab)[0] == "move_forward"          # geodesic: 0.75 m > 0.5 m along the path
    assert decide(True, goal=(3.45, 1.0), proto=hab)[0] == "stop"
    assert decide(False)[0] == "move_forward"
    assert decide(True, goal_stop_fraction=0.0)[0] == "move_forward"
    assert decide(True, goal=(3.45, 1.0), proto=hab, goal_stop_fraction_geodesic=0.0)[0] == "move_forward"
    assert decide(True, ncc=0.5)[0] == "move_forward" and decide(True, ncc=None)[0] == "move_forward"
    assert decide(True, ncc=None, goal_stop_min_ncc=None)[0] == "stop"
    for name in ("goal_stop_fraction", "goal_stop_fraction_geodesic"):
        with pytest.raises(ConfigError, match=name):
            IglConfig(**{name: 1.0}).validate()

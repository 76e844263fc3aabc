"""Agent state, discrete actions with Habitat-like sliding collisions, and the :class:`Simulator`.

Agent state: ``position (3,)`` = (x, y, floor z) of the base, ``yaw`` = heading in the ground plane from +x,
counter-clockwise seen from above (z-up); ``turn_left`` increases yaw. The camera sits ``camera_height_m`` above the
base, looking along the heading with roll 0 and pitch 0 (OpenCV axes: x right, y down, z forward).

Collisions: a forward move is taken in sub-steps of at most half a grid cell. A sub-step that would leave navigable
space is projected onto the wall (the component along the boundary normal, from the signed distance field, is
removed), like habitat-sim's ``try_step`` slides along the navmesh edge; if even that is blocked the agent stops
there. ``collided`` is reported when the end position differs from the commanded one.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import numpy as np

from iglnav_geo.data.frame import RGBDFrame
from iglnav_geo.errors import ConfigError, EpisodeError
from iglnav_geo.geometry.icosphere import rotation_from_pitch_yaw
from iglnav_geo.geometry.se3 import make_pose, quat_to_rot, rot_to_quat
from iglnav_geo.sim.protocols import ACTIONS, ActuationNoise, Protocol


def wrap_angle(a: float) -> float:
    return float((a + math.pi) % (2 * math.pi) - math.pi)


@dataclass
class AgentState:
    position: np.ndarray  # (3,) base on the floor
    yaw: float  # radians

    def copy(self) -> "AgentState":
        return AgentState(np.array(self.position, dtype=np.float64), float(self.yaw))

    @property
    def rotation_quat(self) -> np.ndarray:
        """Body rotation about +z as a TUM-order quaternion (qx, qy, qz, qw) (Habitat's start_rotation layout)."""
        return np.array([0.0, 0.0, math.sin(self.yaw / 2), math.cos(self.yaw / 2)])

    def to_dict(self) -> dict:
        return {"position": [float(v) for v in self.position], "yaw_deg": math.degrees(self.yaw)}


def yaw_from_quat(quat_xyzw) -> float:
    """Yaw about +z of a TUM-order quaternion (Habitat's start_rotation layout)."""
    R = quat_to_rot(np.asarray(quat_xyzw, dtype=np.float64))
    return math.atan2(R[1, 0], R[0, 0])


def quat_from_yaw(yaw: float) -> list:
    return [0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)]


def camera_pose(position: np.ndarray, yaw: float, height: float, pitch: float = 0.0) -> np.ndarray:
    """``T_world_cam`` (4x4) of a roll-free camera ``height`` above ``position`` looking along (pitch, yaw)."""
    p = np.asarray(position, dtype=np.float64).copy()
    p[2] += height
    return make_pose(rotation_from_pitch_yaw(pitch, yaw), p)


def quat_from_rotation(R: np.ndarray) -> list:
    """TUM-order (xyzw) quaternion of ``R``, as a list."""
    return [float(v) for v in rot_to_quat(R)]


@dataclass
class StepResult:
    frame: RGBDFrame
    collided: bool
    done: bool


class Simulator:
    """The embedded RGB-D simulator: a scene, a protocol, the navigable grid and an agent.

    ``reset(position, yaw)`` places the agent; ``step(action)`` moves it and returns the new observation;
    ``observe()`` renders the agent camera. ``path_length`` is the distance actually travelled since reset.
    """

    def __init__(self, scene, protocol: Protocol, noise: Optional[ActuationNoise] = None, seed: int = 0,
                 grid=None):
        from iglnav_geo.sim.navigable import build_navgrid
        from iglnav_geo.sim.sensor import Sensor

        self.scene = scene
        self.protocol = protocol
        self.grid = grid if grid is not None else build_navgrid(scene, protocol.agent_radius_m,
                                                                protocol.agent_height_m)
        self.camera = protocol.agent_camera()
        self.sensor = Sensor(scene, self.camera, protocol.max_depth_m)
        self.noise = noise
        self.rng = np.random.default_rng(seed)
        self.state: Optional[AgentState] = None
        self.steps = 0
        self.path_length = 0.0
        self.collisions = 0
        self.stopped = False
        self.trajectory: list = []

    # ------------------------------------------------------------------ state
    def reset(self, position, yaw: float, render: bool = True) -> Optional[RGBDFrame]:
        p = np.asarray(position, dtype=np.float64).reshape(3).copy()
        if not self.grid.is_navigable(p[:2]):
            raise EpisodeError(f"start position {np.round(p, 3).tolist()} is not on navigable space", "start_position",
                               "a position on the navigable floor of the scene")
        p[2] = self.grid.floor_z
        self.state = AgentState(p, wrap_angle(yaw))
        self.steps = 0
        self.path_length = 0.0
        self.collisions = 0
        self.stopped = False
        self.trajectory = [self.state.copy()]
        return self.observe() if render else None

    def camera_pose(self, state: Optional[AgentState] = None) -> np.ndarray:
        s = state or self.state
        return camera_pose(s.position, s.yaw, self.protocol.camera_height_m)

    def observe(self) -> RGBDFrame:
        return self.sensor.frame(self.camera_pose(), index=self.steps, timestamp=float(self.steps))

    @property
    def done(self) -> bool:
        return self.stopped or self.steps >= self.protocol.max_steps

    # ------------------------------------------------------------------ actions
    def step(self, action: str, render: bool = True) -> StepResult:
        if self.state is None:
            raise ConfigError("simulator stepped before reset", "Simulator.step", "reset(position, yaw) first")
        if action not in ACTIONS:
            raise ConfigError(f"unknown action '{action}'", "action", f"one of {', '.join(ACTIONS)}")
        if self.done:
            raise EpisodeError("episode is over", f"step {self.steps}", "reset before stepping again")
        collided = False
        pr = self.protocol
        s = self.state
        if action == "stop":
            self.stopped = True
        elif action in ("turn_left", "turn_right"):
            a = pr.turn_angle * (1 if action == "turn_left" else -1)
            if self.noise is not None:
                a += math.radians(self.rng.normal(0.0, self.noise.turn_std_deg * self.noise.multiplier))
            s.yaw = wrap_angle(s.yaw + a)
        else:
            d = pr.forward_step_m
            lateral = 0.0
            dyaw = 0.0
            if self.noise is not None:
                m = self.noise.multiplier
                d += self.rng.normal(0.0, self.noise.forward_std_m * m)
                lateral = self.rng.normal(0.0, self.noise.lateral_std_m * m)
                dyaw = math.radians(self.rng.normal(0.0, self.noise.forward_yaw_std_deg * m))
            c, sn = math.cos(s.yaw), math.sin(s.yaw)
            delta = np.array([d * c + lateral * sn, d * sn - lateral * c])
            new_xy, collided = self.try_step(s.position[:2], delta)
            self.path_length += float(np.linalg.norm(new_xy - s.position[:2]))
            s.position[:2] = new_xy
            s.yaw = wrap_angle(s.yaw + dyaw)
        self.steps += 1
        self.collisions += int(collided)
        self.trajectory.append(s.copy())
        frame = self.observe() if render else None
        return StepResult(frame=frame, collided=collided, done=self.done)

    def try_step(self, start_xy: np.ndarray, delta: np.ndarray) -> tuple[np.ndarray, bool]:
        """Move ``start_xy`` by ``delta`` on navigable space, sliding along walls. Returns (end, collided)."""
        g = self.grid
        p = np.asarray(start_xy, dtype=np.float64).copy()
        delta = np.asarray(delta, dtype=np.float64)
        L = float(np.linalg.norm(delta))
        if L < 1e-12:
            return p, False
        n_sub = max(1, int(math.ceil(L / (g.cell / 2))))
        sub = delta / n_sub
        collided = False
        eps = g.cell * 0.25
        for _ in range(n_sub):
            q = p + sub
            if g.is_navigable(q):
                p = q
                continue
            collided = True
            # boundary normal (into free space) from the signed distance field's gradient
            gx = (g.signed_distance(p + [eps, 0]) - g.signed_distance(p - [eps, 0])) / (2 * eps)
            gy = (g.signed_distance(p + [0, eps]) - g.signed_distance(p - [0, eps])) / (2 * eps)
            n = np.array([gx, gy], dtype=np.float64)
            nn = np.linalg.norm(n)
            moved = False
            if nn > 1e-9:
                n /= nn
                along = sub - min(0.0, float(sub @ n)) * n
                if float(sub @ n) < 0 and g.is_navigable(p + along):
                    p = p + along
                    moved = True
            if not moved:
                for cand in (np.array([sub[0], 0.0]), np.array([0.0, sub[1]])):
                    if np.linalg.norm(cand) > 1e-12 and g.is_navigable(p + cand):
                        p = p + cand
                        moved = True
                        break
            if not moved:
                break
        return p, collided

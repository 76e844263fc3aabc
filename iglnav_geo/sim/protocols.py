"""Evaluation protocols as typed config dataclasses (degrees in the config, radians through the properties).

=================  =========  ======  =====  ==========================  ====  ==========================
protocol           forward    turn    steps  success                     STOP  agent camera
=================  =========  ======  =====  ==========================  ====  ==========================
nrns               0.25 m     15 deg  500    1.0 m Euclidean (XY plane)  no    320x240, HFOV 120 deg
freeview-narrow    0.25 m     15 deg  500    1.0 m Euclidean (XY plane)  no    320x240, HFOV 120 deg
freeview-wide      0.25 m     15 deg  500    1.0 m Euclidean (XY plane)  no    320x240, HFOV 120 deg
habitat            0.25 m     10 deg  1000   1.0 m geodesic (parameter)  yes   256x256, HFOV 90 deg
=================  =========  ======  =====  ==========================  ====  ==========================

Goal cameras: NRNS takes the goal photo with the agent's own camera at the goal (pitch 0). Free-view goal cameras
have HFOV 50-75 deg (narrow) or 75-100 deg (wide), height 0.5-2.0 m above the floor, pitch -40..+40 deg, roll 0,
and a resolution other than the agent's. Habitat ImageNav takes it with the agent's 256x256 camera at the goal.
Agent body everywhere: habitat-lab's AgentConfig defaults, a cylinder of height 1.5 m and radius 0.1 m, camera at
1.25 m. Difficulty by geodesic start-goal distance: easy 1.5-3 m, medium 3-5 m, hard 5-10 m.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Optional

from iglnav_geo.config import ConfigBase
from iglnav_geo.errors import ConfigError, Hint
from iglnav_geo.geometry.camera import Camera

DIFFICULTY_BINS = {"easy": (1.5, 3.0), "medium": (3.0, 5.0), "hard": (5.0, 10.0)}
STRAIGHT_RATIO = 1.2  # geodesic / Euclidean below this ...
STRAIGHT_HEADING_DEG = 35.0  # ... and heading change at most this: "straight"
ACTIONS = ("move_forward", "turn_left", "turn_right", "stop")
AGENT_POSES = ("gt", "noisy", "none")


@dataclass(frozen=True)
class ActuationNoise(ConfigBase):
    """Habitat-style actuation noise (Gaussian, per action; multiplied by ``multiplier``).

    move_forward: the travelled distance gets ``N(0, forward_std_m)``, a sideways slip ``N(0, lateral_std_m)`` and
    the heading ``N(0, forward_yaw_std_deg)``; turns get ``N(0, turn_std_deg)`` on the angle. Defaults are of the
    size of habitat-sim's LoCoBot (pyrobot) noise models.
    """

    forward_std_m: float = 0.025      # move_forward: std of the travelled distance, metres
    lateral_std_m: float = 0.012      # move_forward: std of the sideways slip, metres
    forward_yaw_std_deg: float = 0.9  # move_forward: std of the heading change, degrees
    turn_std_deg: float = 1.8         # turns: std of the turned angle, degrees
    multiplier: float = 1.0           # every std times this (0: no noise)


@dataclass(frozen=True)
class Protocol(ConfigBase):
    """One evaluation protocol (the module docstring's table)."""

    name: str                           # the protocol's name in results
    forward_step_m: float = 0.25        # move_forward distance, metres
    turn_angle_deg: float = 15.0        # turn_left / turn_right angle, degrees
    max_steps: int = 500                # actions per episode, at most
    success_distance_m: float = 1.0     # success radius around the goal, metres
    success_metric: str = "euclidean_xy"  # distance of success: "euclidean_xy" (ground plane) or "geodesic"
    stop_required: bool = False         # success needs the stop action (else the final position counts)
    agent_width: int = 320              # agent camera width, pixels
    agent_height_px: int = 240          # agent camera height, pixels
    agent_hfov_deg: float = 120.0       # agent camera horizontal field of view, degrees
    camera_height_m: float = 1.25       # agent camera above the floor, metres
    agent_height_m: float = 1.5         # agent body (cylinder) height, metres
    agent_radius_m: float = 0.1         # agent body radius, metres
    max_depth_m: float = 10.0           # depth sensor range, metres
    goal_camera: str = "agent"          # "agent" (the agent's camera at the goal, pitch 0) or "freeview"
    goal_hfov_range_deg: tuple = (120.0, 120.0)   # free-view goal camera HFOV, (LO, HI) degrees
    goal_height_range_m: tuple = (1.25, 1.25)     # goal camera above the floor, (LO, HI) metres
    goal_pitch_range_deg: tuple = (0.0, 0.0)      # goal camera pitch, (LO, HI) degrees
    goal_resolutions: tuple = ((320, 240),)       # goal photo (width, height) choices, pixels
    fov_split: str = "agent"            # the episodes' FOV split name in results: "agent", "narrow" or "wide"
    difficulty_bins: dict = field(default_factory=lambda: dict(DIFFICULTY_BINS))  # name -> (LO, HI) geodesic
    #                                     start-goal distance, metres
    agent_pose: str = "gt"              # the pose the agent's frames carry (recorded in every result): "gt" the
    #                                     true T_world_cam (posed RGB-D), "noisy" dead-reckoned from the commanded
    #                                     actions, "none" no pose
    goal_depth: bool = False            # the goal photo comes with its depth (an RGB-D goal camera); off: a phone
    #                                     photo has none, and the fine stage runs its 2D-3D path

    def validate(self) -> "Protocol":
        if self.agent_pose not in AGENT_POSES:
            raise ConfigError(f"agent pose '{self.agent_pose}'", "Protocol.agent_pose", " | ".join(AGENT_POSES),
                              hint=Hint("agent_pose"))
        checks = (("forward_step_m", self.forward_step_m > 0, "> 0 metres"),
                  ("turn_angle_deg", 0 < self.turn_angle_deg < 180, "in (0, 180) degrees"),
                  ("max_steps", self.max_steps >= 1, ">= 1"),
                  ("success_distance_m", self.success_distance_m > 0, "> 0 metres"),
                  ("agent_width", self.agent_width >= 8, ">= 8 pixels"),
                  ("agent_height_px", self.agent_height_px >= 8, ">= 8 pixels"),
                  ("agent_hfov_deg", 0 < self.agent_hfov_deg < 180, "in (0, 180) degrees"),
                  ("max_depth_m", self.max_depth_m > 0, "> 0 metres"),
                  ("goal_hfov_range_deg", len(self.goal_hfov_range_deg) == 2
                   and 0 < self.goal_hfov_range_deg[0] <= self.goal_hfov_range_deg[1] < 180, "LO <= HI in (0, 180)"))
        for name, ok, expected in checks:
            if not ok:
                raise ConfigError(f"protocol field {name} is {getattr(self, name)!r}", name, expected)
        return self

    @property
    def turn_angle(self) -> float:
        return math.radians(self.turn_angle_deg)

    @property
    def agent_hfov(self) -> float:
        return math.radians(self.agent_hfov_deg)

    def agent_camera(self) -> Camera:
        return Camera.from_hfov(self.agent_width, self.agent_height_px, self.agent_hfov)

    def with_success_distance(self, d: Optional[float]) -> "Protocol":
        if d is None:
            return self
        if not (d > 0):
            raise ConfigError(f"success distance {d}", "success_distance", "a distance > 0 metres",
                              hint=Hint("success_distance"))
        return replace(self, success_distance_m=float(d))


_FREE_RES = ((480, 360), (400, 300), (360, 270), (384, 288), (448, 336))

PROTOCOLS = {
    "nrns": Protocol(name="nrns"),
    "freeview-narrow": Protocol(name="freeview-narrow", goal_camera="freeview", goal_hfov_range_deg=(50.0, 75.0),
                                goal_height_range_m=(0.5, 2.0), goal_pitch_range_deg=(-40.0, 40.0),
                                goal_resolutions=_FREE_RES, fov_split="narrow"),
    "freeview-wide": Protocol(name="freeview-wide", goal_camera="freeview", goal_hfov_range_deg=(75.0, 100.0),
                              goal_height_range_m=(0.5, 2.0), goal_pitch_range_deg=(-40.0, 40.0),
                              goal_resolutions=_FREE_RES, fov_split="wide"),
    "habitat": Protocol(name="habitat", turn_angle_deg=10.0, max_steps=1000, success_metric="geodesic",
                        stop_required=True, agent_width=256, agent_height_px=256, agent_hfov_deg=90.0,
                        goal_hfov_range_deg=(90.0, 90.0),
                        goal_resolutions=((256, 256),)),
}


def get_protocol(name: str, success_distance: Optional[float] = None) -> Protocol:
    if name not in PROTOCOLS:
        raise ConfigError(f"unknown protocol '{name}'", "protocol", f"one of {', '.join(PROTOCOLS)}",
                          hint=Hint("protocol"))
    return PROTOCOLS[name].with_success_distance(success_distance)


def difficulty_of(geodesic: float, bins: Optional[dict] = None) -> Optional[str]:
    """'easy' / 'medium' / 'hard' for a geodesic distance (None outside every bin). Bins are [lo, hi)."""
    for name, (lo, hi) in (bins or DIFFICULTY_BINS).items():
        if lo <= geodesic < hi:
            return name
    return None


def path_type_of(geodesic: float, euclidean: float, heading_change: float) -> str:
    """'straight' when geodesic / Euclidean < 1.2 and |heading change| <= 35 deg (radians in), else 'curved'."""
    ratio = geodesic / max(euclidean, 1e-9)
    return "straight" if ratio < STRAIGHT_RATIO and abs(heading_change) <= math.radians(STRAIGHT_HEADING_DEG) + 1e-12 \
        else "curved"

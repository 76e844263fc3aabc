"""The ``Robot`` protocol (observe -> RGBDFrame; act(action) or a velocity command), the ``FrameSource`` protocol
that recorded bags and live cameras share, and the robots built on them: a replay robot for tests, a robot driven
by any frame source, and the simulator as a robot."""
from __future__ import annotations

import math
from typing import Callable, Iterator, Optional, Protocol, Sequence, runtime_checkable

import numpy as np

from iglnav_geo.data.frame import RGBDFrame
from iglnav_geo.errors import ConfigError, EpisodeError

ACTIONS = ("move_forward", "turn_left", "turn_right", "stop")


@runtime_checkable
class FrameSource(Protocol):
    """Anything that yields RGB-D frames in time order: a recorded bag, a live camera. ``camera``: intrinsics of
    the colour-aligned depth; frames carry ``T_world_cam=None`` (a robot has no ground truth)."""

    camera: object

    def __iter__(self) -> Iterator[RGBDFrame]: ...

    def close(self) -> None: ...


@runtime_checkable
class Robot(Protocol):
    """What the navigation loop drives. ``observe()`` the newest frame; ``act(action)`` one discrete action
    (``move_forward`` / ``turn_left`` / ``turn_right`` / ``stop``); ``command_velocity(v, omega, duration)`` a
    body-frame velocity (m/s, rad/s about +z) held for ``duration`` seconds; ``done`` once nothing more comes."""

    def observe(self) -> RGBDFrame: ...

    def act(self, action: str) -> None: ...

    def command_velocity(self, v_mps: float, omega_rps: float, duration_s: float) -> None: ...

    @property
    def done(self) -> bool: ...

    def close(self) -> None: ...


def _check_action(action: str) -> None:
    if action not in ACTIONS:
        raise ConfigError(f"unknown action '{action}'", "Robot.act", f"one of {', '.join(ACTIONS)}")


class ReplayRobot:
    """Plays a recorded sequence (a Dataset view or a list of frames): every action advances one frame.

    The recorded poses are hidden from ``observe()`` unless ``keep_poses`` (a real robot has none); they stay
    available as ``ground_truth()`` for scoring. Actions and velocity commands are logged in ``commands``.
    """

    def __init__(self, frames: Sequence[RGBDFrame], keep_poses: bool = False):
        if len(frames) == 0:
            raise EpisodeError("nothing to replay", "ReplayRobot", "at least one frame")
        self.frames = frames
        self.keep_poses = keep_poses
        self.i = 0
        self.commands: list = []
        self.stopped = False

    @property
    def camera(self):
        return self.frames[0].camera

    def observe(self) -> RGBDFrame:
        f = self.frames[self.i]
        if self.keep_poses:
            return f
        return RGBDFrame(rgb=f.rgb, depth=f.depth, camera=f.camera, T_world_cam=None, timestamp=f.timestamp,
                         index=f.index, meta=dict(f.meta))

    @property
    def frames_left(self) -> int:
        """Frames still to observe, the current one included."""
        return len(self.frames) - self.i

    def ground_truth(self) -> Optional[np.ndarray]:
        """``(i + 1, 4, 4)`` recorded poses of the frames played so far, or None if any is missing."""
        gt = [self.frames[k].T_world_cam for k in range(self.i + 1)]
        if any(T is None for T in gt):
            return None
        return np.stack(gt)

    def _advance(self, cmd: dict) -> None:
        if self.done:
            raise EpisodeError("replay is over", f"frame {self.i}", "no action after the last frame or stop")
        self.commands.append(cmd)
        self.i += 1

    def act(self, action: str) -> None:
        _check_action(action)
        if action == "stop":
            self.commands.append({"action": action})
            self.stopped = True
            return
        self._advance({"action": action})

    def command_velocity(self, v_mps: float, omega_rps: float, duration_s: float) -> None:
        self._advance({"v_mps": float(v_mps), "omega_rps": float(omega_rps), "duration_s": float(duration_s)})

    @property
    def done(self) -> bool:
        """Stopped, or the current frame is the last one."""
        return self.stopped or self.i >= len(self.frames) - 1

    def close(self) -> None:
        pass


class SourceRobot:
    """A robot whose eyes are a :class:`FrameSource` (a ROS bag, a RealSense): ``observe()`` gives the next frame.

    ``send(command: dict)`` forwards actions / velocity commands to the base (e.g. a ROS publisher); without it
    commands are only logged (replaying a bag: the recording does not react).
    """

    def __init__(self, source: FrameSource, send: Optional[Callable[[dict], None]] = None):
        self.source = source
        self.camera = source.camera
        self.send = send
        self.commands: list = []
        self._it = iter(source)
        self._ended = False
        self.stopped = False
        self._cur = self._pull()
        if self._cur is None:
            raise EpisodeError("the frame source gave no frame", "SourceRobot", "at least one frame")
        self._next = self._pull()  # one frame of look-ahead: ``done`` is known before acting

    def _pull(self) -> Optional[RGBDFrame]:
        try:
            return next(self._it)
        except StopIteration:
            self._ended = True
            return None

    def observe(self) -> RGBDFrame:
        return self._cur

    def _command(self, cmd: dict) -> None:
        self.commands.append(cmd)
        if self.send is not None:
            self.send(cmd)
        if self._next is None:
            raise EpisodeError("the frame source has ended", "SourceRobot", "no action after the last frame")
        self._cur, self._next = self._next, self._pull()

    def act(self, action: str) -> None:
        _check_action(action)
        if action == "stop":
            self.stopped = True
            self.commands.append({"action": action})
            if self.send is not None:
                self.send({"action": action})
            return
        self._command({"action": action})

    def command_velocity(self, v_mps: float, omega_rps: float, duration_s: float) -> None:
        self._command({"v_mps": float(v_mps), "omega_rps": float(omega_rps), "duration_s": float(duration_s)})

    @property
    def done(self) -> bool:
        """Stopped, or the current frame is the last one."""
        return self.stopped or self._next is None

    def close(self) -> None:
        self.source.close()


class SimRobot:
    """The embedded simulator behind the Robot protocol (noise and all): the pose is hidden unless
    ``keep_poses``; ``ground_truth()`` gives the simulator's true camera poses for scoring."""

    def __init__(self, sim, keep_poses: bool = False):
        if sim.state is None:
            raise ConfigError("simulator has not been reset", "SimRobot", "sim.reset(position, yaw) first")
        self.sim = sim
        self.camera = sim.camera
        self.keep_poses = keep_poses
        self.commands: list = []
        self._gt = [sim.camera_pose()]
        self._frame = sim.observe()

    def observe(self) -> RGBDFrame:
        f = self._frame
        if self.keep_poses:
            return f
        return RGBDFrame(rgb=f.rgb, depth=f.depth, camera=f.camera, T_world_cam=None, timestamp=f.timestamp,
                         index=f.index, meta=dict(f.meta))

    def ground_truth(self) -> np.ndarray:
        return np.stack(self._gt)

    def act(self, action: str) -> None:
        _check_action(action)
        self.commands.append({"action": action})
        r = self.sim.step(action)
        self._frame = r.frame
        self._gt.append(self.sim.camera_pose())

    def command_velocity(self, v_mps: float, omega_rps: float, duration_s: float) -> None:
        """Turned into the nearest sequence of discrete actions (turn first, then forward steps)."""
        pr = self.sim.protocol
        self.commands.append({"v_mps": float(v_mps), "omega_rps": float(omega_rps), "duration_s": float(duration_s)})
        turns = int(round(omega_rps * duration_s / pr.turn_angle))
        steps = int(round(v_mps * duration_s / pr.forward_step_m))
        if steps < 0:
            raise ConfigError(f"backward velocity {v_mps} m/s", "command_velocity", "v >= 0 (no reverse action)")
        for a in ["turn_left" if turns > 0 else "turn_right"] * abs(turns) + ["move_forward"] * steps:
            if self.done:
                break
            self.act(a)

    @property
    def done(self) -> bool:
        return self.sim.done

    def close(self) -> None:
        pass


def yaw_of(T: np.ndarray) -> float:
    """Heading (rad, about world +z) of a camera pose: its optical axis projected onto the ground plane."""
    z = np.asarray(T)[:3, 2]
    return math.atan2(z[1], z[0])

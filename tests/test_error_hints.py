"""Library errors speak in library terms (option and field names, never command-line flags) and may carry a
:class:`~iglnav_geo.errors.Hint`; only the CLI words the hint as a flag."""
from __future__ import annotations

import numpy as np
import pytest

from iglnav_geo.errors import ConfigError, DataError, FormatError, Hint, IglnavError


def test_hint_is_part_of_the_library_message_without_flags():
    e = DataError("frame has no pose", "frame 3", "a pose", hint=Hint("poses", "kiss-icp"))
    assert str(e) == "frame has no pose, frame 3, expected a pose (hint: set poses = kiss-icp)"
    assert e.message == "frame has no pose, frame 3, expected a pose" and e.hint.option == "poses"
    assert str(IglnavError("x")) == "x" and IglnavError("x").hint is None


@pytest.mark.parametrize("raise_it, option", [
    (lambda: __import__("iglnav_geo.data.base", fromlist=["get_reader"]).get_reader("kitti"), "format"),
    (lambda: __import__("iglnav_geo.sim.protocols", fromlist=["get_protocol"]).get_protocol("pointnav"), "protocol"),
    (lambda: __import__("iglnav_geo.sim.protocols", fromlist=["get_protocol"]).get_protocol("nrns", -1.0),
     "success_distance"),
    (lambda: __import__("iglnav_geo.odometry.run", fromlist=["OdometryConfig"]).OdometryConfig(method="x").validate(),
     "method"),
    (lambda: __import__("iglnav_geo.navigate.agents", fromlist=["make_agent"]).make_agent("nobody", None), "agent"),
    (lambda: __import__("iglnav_geo.sim.scenes", fromlist=["up_rotation"]).up_rotation("w"), "up_axis"),
])
def test_library_errors_name_no_flag_and_hint_the_option(raise_it, option):
    with pytest.raises((ConfigError, FormatError)) as e:
        raise_it()
    assert "--" not in str(e.value)
    assert e.value.hint == Hint(option)


def test_an_unposed_frame_hints_at_odometry_poses():
    from iglnav_geo.data.frame import RGBDFrame
    from iglnav_geo.geometry.camera import Camera

    f = RGBDFrame(np.zeros((4, 4, 3), np.uint8), np.ones((4, 4), np.float32), Camera(4, 4, 4.0, 4.0, 1.5, 1.5))
    with pytest.raises(DataError) as e:
        f.points_world()
    assert "--" not in str(e.value) and e.value.hint == Hint("poses", "kiss-icp")


def test_the_cli_words_the_hint_as_a_flag(tmp_path, capsys):
    from iglnav_geo.cli import main

    assert main(["info", str(tmp_path), "--format", "kitti"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: unknown dataset format 'kitti'")
    assert "--format" in err[0] and "try --format" not in err[0]  # it was given: named as the place, not a hint


def test_a_hint_names_the_flag_only_when_it_was_not_given():
    from iglnav_geo.cli import error_line

    e = ConfigError("frame range '100:200:2' selects no frames", "frames", "frame numbers 0..99", hint=Hint("frames"))
    assert error_line(e, ["map", "d", "--out", "m"]) == (
        "error: frame range '100:200:2' selects no frames, frames, expected frame numbers 0..99; try --frames")
    given = error_line(e, ["map", "d", "--frames", "100:200:2", "--out", "m"])
    assert given == "error: frame range '100:200:2' selects no frames, --frames, expected frame numbers 0..99"
    e = DataError("frame has no pose", "frame 3", "a pose", hint=Hint("poses", "kiss-icp"))
    assert error_line(e, ["map", "d", "--poses", "gt"]).endswith("expected a pose; try --poses kiss-icp")

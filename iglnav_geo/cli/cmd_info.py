"""``iglnav info DATA``: detected format, frame count, camera, pose availability (validates the first frame)."""
from __future__ import annotations

from typing import Optional

import numpy as np
import typer

from iglnav_geo.cli.app import app


@app.command()
def info(
    data: str = typer.Argument(..., help="dataset folder (7-Scenes, 3DMatch, TUM, Replica, ScanNet, Redwood, native)"),
    format: Optional[str] = typer.Option(None, "--format", "-f", help="skip auto-detection: the format name"),
    json_out: bool = typer.Option(False, "--json", help="print one JSON object"),
    check: bool = typer.Option(False, "--check", help="read and validate every frame (not only the first)"),
    quiet: bool = typer.Option(False, "--quiet", help="no progress bar (with --check)"),
    max_depth: float = typer.Option(20.0, "--max-depth", help="depth beyond this (metres) counts as invalid"),
    camera_json: Optional[str] = typer.Option(None, "--camera-json",
                                              help="also write the dataset's camera as a CAMERA JSON file "
                                                   "(for render --camera, localize --goal-camera)"),
    registration: Optional[str] = typer.Option(None, "--registration",
                                               help="7-Scenes: colour_to_depth (default) | depth_to_colour | none"),
    calibration: Optional[str] = typer.Option(None, "--calibration", help="7-Scenes: colour-calibration JSON"),
    ground_truth: Optional[str] = typer.Option(None, "--ground-truth", help="7-Scenes: kinectfusion | sfm"),
) -> None:
    """Describe an RGB-D dataset: format, frames, camera, poses. Reads the first frame (all with --check).

    Frame numbers are the dataset's own (file numbers); numbers with no frame are listed as gaps.

    Example: iglnav info ../shared/data/7scenes-redkitchen --camera-json runs/cam.json
    """
    from iglnav_geo.cli.common import check_out_file, echo, print_json, progress, set_quiet
    from iglnav_geo.data import open_dataset
    from iglnav_geo.errors import ConfigError, DataError

    set_quiet(quiet)
    if not max_depth > 0:
        raise ConfigError(f"max depth {max_depth}", "--max-depth", "a positive number of metres")
    if camera_json is not None:
        check_out_file(camera_json, "--camera-json", (".json",))
    from iglnav_geo.data.sevenscenes import reader_options

    ds = open_dataset(data, format=format, max_depth=max_depth,
                      **reader_options(data, format, registration, calibration, ground_truth))
    if len(ds) == 0:
        raise DataError("dataset has no frames", data, "at least one frame")
    first = ds[0]
    checked = ds.check(progress=lambda it: progress(it, total=len(ds), desc="checking frames")) if check else 1
    d = ds.info()
    valid = first.depth > 0
    d["first_frame"] = {
        "color": first.meta.get("color_path"),
        "depth": first.meta.get("depth_path"),
        "valid_depth_fraction": float(valid.mean()),
        "depth_range": [float(first.depth[valid].min()), float(first.depth[valid].max())] if valid.any() else None,
    }
    d["checked_frames"] = checked
    if camera_json is not None:
        ds.camera.to_json(camera_json)
        d["camera_json"] = camera_json
    if ds.has_poses:
        P = ds.poses()
        steps = np.linalg.norm(np.diff(P[:, :3, 3], axis=0), axis=1) if len(P) > 1 else np.zeros(0)
        d["path_length"] = float(steps.sum())
    if json_out:
        print_json(d)
        return
    c = ds.camera
    echo(f"{ds.path}: {ds.format}, {len(ds)} frames, camera {c.width}x{c.height} fx={c.fx:g} fy={c.fy:g} "
         f"cx={c.cx:g} cy={c.cy:g} (hfov {np.degrees(c.hfov):.1f} deg)")
    t = d["timestamps"]
    echo(f"poses: {'yes' if ds.has_poses else 'no'}"
         + (f", path length {d['path_length']:.2f} m" if "path_length" in d else "")
         + f"; timestamps {t[0]:.3f}..{t[1]:.3f} s; depth scale {ds.depth_scale:g}/m; world: {d['world']}")
    if d.get("registration"):
        r = d["registration"]
        cal = r.get("calibration") or {}
        cc = cal.get("colour_camera")
        echo(f"registration: {r['model']}" + (f" (colour camera fx={cc['fx']:g}, calibration {cal['source']})"
                                              if cc and r["model"] != "none" else ""))
    if d.get("ground_truth") and d["ground_truth"]["source"] == "sfm":
        res = d["ground_truth"]["residual_after_alignment"]
        echo(f"ground truth: sfm aligned to kinectfusion, residual {100 * res['median_m']:.1f} cm / "
             f"{res['median_deg']:.2f} deg (median)")
    fr = d["first_frame"]
    rng = fr["depth_range"]
    echo(f"First frame: {100 * fr['valid_depth_fraction']:.1f}% valid depth"
         + (f", {rng[0]:.2f}..{rng[1]:.2f} m" if rng else "") + f"; checked {checked} frame(s).")
    fn = d["frame_numbers"]
    if d["gaps"]:
        runs = ", ".join(f"{a}" if a == b else f"{a}..{b}" for a, b in d["gaps"][:8])
        more = f" and {len(d['gaps']) - 8} more" if len(d["gaps"]) > 8 else ""
        absent = sum(b - a + 1 for a, b in d["gaps"])
        echo(f"Frame numbers run {fn[0]}..{fn[1]} with {absent} absent (gaps: {runs}{more}); --frames selects by "
             "these numbers, so a gap selects nothing.")
    if camera_json is not None:
        echo(f"Wrote the camera to {camera_json}.")


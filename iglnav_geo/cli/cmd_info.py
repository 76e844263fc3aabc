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
                                              help="also write the camera of the dataset's colour photos as a "
                                                   "CAMERA JSON file (for localize --goal-camera); where the "
                                                   "frames' camera differs (7-Scenes: the depth camera), it goes "
                                                   "to FILE's stem + '.depth.json' (for render --camera)"),
    registration: Optional[str] = typer.Option(None, "--registration",
                                               help="7-Scenes: colour_to_depth (default) | depth_to_colour | none"),
    calibration: Optional[str] = typer.Option(None, "--calibration", help="7-Scenes: colour-calibration JSON"),
    ground_truth: Optional[str] = typer.Option(None, "--ground-truth", help="7-Scenes: kinectfusion | sfm"),
) -> None:
    """Describe an RGB-D dataset: format, frames, camera, poses. Reads the first frame (all with --check).

    Frame numbers are the dataset's own (file numbers); numbers with no frame are listed as gaps. The lens model
    in force is printed: a dataset whose images carry lens distortion (TUM freiburg1/2) is undistorted at read
    time and every frame is the pinhole camera printed. TUM: the association tolerance and the timestamp the
    poses are taken at are printed too.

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
        d["camera_json"] = _write_cameras(ds, camera_json)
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
    lens = d.get("lens") or {}
    if "coefficients" in lens:
        rc = lens["raw_camera"]
        echo(f"lens: {lens['model']}; raw camera fx={rc['fx']:g} fy={rc['fy']:g} cx={rc['cx']:g} cy={rc['cy']:g}, "
             f"distortion k1 k2 p1 p2 k3 = {' '.join(f'{v:g}' for v in lens['coefficients'])} "
             f"({lens.get('source', '')}); frames are the pinhole camera above ({lens['new_camera']})")
    elif lens:
        echo(f"lens: {lens['model']}" + (f"; distortion source: {lens['source']}" if lens.get("source") else ""))
    if d.get("association"):
        a = d["association"]
        cd = a["colour_minus_depth_s"]
        echo(f"association: depth to the nearest colour image within {1000 * a['max_difference_s']:g} ms "
             f"(colour - depth: median {1000 * cd['median']:+.1f} ms, max |{1000 * cd['max_abs']:.1f}| ms); "
             f"frame time and pose time: the colour timestamp"
             + (f" + {1000 * d.get('time_offset', 0.0):+g} ms" if d.get("time_offset") else ""))
    if camera_json is not None:
        cj = d["camera_json"]
        echo(f"Wrote the camera of the colour photos to {cj['colour']}"
             + (f" and the frames' camera ({cj['frames_what']}) to {cj['frames']}." if cj.get("frames") else
                " (the frames' camera too)."))
        if cj.get("note"):
            echo(f"That is {cj['note']}.")


def _write_cameras(ds, path: str) -> dict:
    """Write the colour photos' camera to ``path``; where the frames' camera differs, write it beside."""
    from pathlib import Path

    reg = (ds.meta.get("registration") or {}) if isinstance(ds.meta.get("registration"), dict) else {}
    cal = getattr(ds, "calibration", None)
    colour = ds.camera
    frames_what = None
    if cal is not None and reg.get("model") != "depth_to_colour":
        colour = cal.colour_camera
        frames_what = f"the depth camera, registration {reg.get('model', 'none')}"
    colour.to_json(path)
    out = {"colour": path, "colour_camera": colour.to_dict()}
    if colour != ds.camera:
        p = Path(path)
        fpath = str(p.with_name(p.stem + ".depth.json"))
        ds.camera.to_json(fpath)
        out.update(frames=fpath, frames_camera=ds.camera.to_dict(), frames_what=frames_what)
    if getattr(ds, "undistorter", None) is not None:
        out["note"] = ("the pinhole camera of the undistorted frames; a raw photo from this dataset carries lens "
                       "distortion (lens.coefficients): undistort it before using this camera")
    return out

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
    from iglnav_geo.cli.common import check_out_file, print_json, progress, set_quiet
    from iglnav_geo.pipelines.info_job import InfoJob, describe

    set_quiet(quiet)
    job = InfoJob(data=data, format=format, max_depth=max_depth, check=check, camera_json=camera_json,
                  registration=registration, calibration=calibration, ground_truth=ground_truth).validate()
    if camera_json is not None:
        check_out_file(camera_json, "--camera-json", (".json",))
    d = describe(job, progress=lambda it, total: progress(it, total=total, desc="checking frames"))
    if json_out:
        print_json(d)
        return
    _print_summary(d)
    _print_lens_and_files(d)


def _print_summary(d: dict) -> None:
    """The dataset, its camera and poses, registration, ground truth, the first frame and the frame-number gaps."""
    from iglnav_geo.cli.common import echo
    from iglnav_geo.geometry.camera import fov_from_focal

    c = d["camera"]
    echo(f"{d['path']}: {d['format']}, {d['frames']} frames, camera {c['width']}x{c['height']} fx={c['fx']:g} "
         f"fy={c['fy']:g} cx={c['cx']:g} cy={c['cy']:g} (hfov {np.degrees(fov_from_focal(c['width'], c['fx'])):.1f} "
         "deg)")
    t = d["timestamps"]
    echo(f"poses: {'yes' if d['poses'] else 'no'}"
         + (f", path length {d['path_length']:.2f} m" if "path_length" in d else "")
         + f"; timestamps {t[0]:.3f}..{t[1]:.3f} s; depth scale {d['depth_scale']:g}/m; world: {d['world']}")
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
         + (f", {rng[0]:.2f}..{rng[1]:.2f} m" if rng else "") + f"; checked {d['checked_frames']} frame(s).")
    fn = d["frame_numbers"]
    if d["gaps"]:
        runs = ", ".join(f"{a}" if a == b else f"{a}..{b}" for a, b in d["gaps"][:8])
        more = f" and {len(d['gaps']) - 8} more" if len(d["gaps"]) > 8 else ""
        absent = sum(b - a + 1 for a, b in d["gaps"])
        echo(f"Frame numbers run {fn[0]}..{fn[1]} with {absent} absent (gaps: {runs}{more}); --frames selects by "
             "these numbers, so a gap selects nothing.")


def _print_lens_and_files(d: dict) -> None:
    """The lens model in force, TUM's colour / depth association, and the camera files written."""
    from iglnav_geo.cli.common import echo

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
    if "camera_json" in d:
        cj = d["camera_json"]
        echo(f"Wrote the camera of the colour photos to {cj['colour']}"
             + (f" and the frames' camera ({cj['frames_what']}) to {cj['frames']}." if cj.get("frames") else
                " (the frames' camera too)."))
        if cj.get("note"):
            echo(f"That is {cj['note']}.")

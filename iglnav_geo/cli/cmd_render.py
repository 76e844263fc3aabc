"""``iglnav render MAPDIR --pose POSE --camera CAMERA --out IMG``: colour and depth rendered from a Gaussian map."""
from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from iglnav_geo.cli.app import app


@app.command()
def render(
    mapdir: str = typer.Argument(..., help="map directory holding map.ply (or a 3DGS .ply file itself)"),
    pose: Optional[str] = typer.Option(None, "--pose",
                                       help="camera-to-world pose: 4x4 matrix text file or one TUM line, in the "
                                            "map's world (see --pose-frame)"),
    frame: Optional[int] = typer.Option(None, "--frame",
                                        help="render from line N (0 = first pose) of the map's trajectory.txt "
                                             "instead of --pose"),
    pose_frame: str = typer.Option("map", "--pose-frame",
                                   help="map (the pose is in the map's world, as trajectory.txt) | dataset (the "
                                        "dataset's own frame, e.g. a 7-Scenes .pose.txt; converted with the "
                                        "map's config.json)"),
    camera: str = typer.Option(..., "--camera", help='CAMERA JSON {"width", "height", "fx", "fy", "cx", "cy"}'),
    out: str = typer.Option(..., "--out", help="colour image to write (.png); depth goes beside it"),
    depth_out: Optional[str] = typer.Option(None, "--depth-out",
                                            help="16-bit depth PNG in mm (default: OUT's stem + '_depth.png')"),
    backend: str = typer.Option("auto", "--backend", help="auto | numba | torch (slow reference) | gsplat (CUDA)"),
    depth_mode: str = typer.Option("surface", "--depth-mode",
                                   help="surface (ray-Gaussian depth, default) | centre (each Gaussian's centre "
                                        "depth, classic 3DGS; what gsplat renders)"),
    background: str = typer.Option("0,0,0", "--background", help="background colour r,g,b in [0, 1]"),
    min_alpha: float = typer.Option(0.5, "--min-alpha",
                                    help="depth is written as 0 (invalid) where the map's coverage is below this"),
    json_out: bool = typer.Option(False, "--json", help="print the result as one JSON object"),
) -> None:
    """Render colour (PNG) and expected depth (16-bit PNG, millimetres, 0 = invalid) from a Gaussian map.

    The pose is in the map's world. Readers re-express some datasets' worlds (7-Scenes is rotated so gravity is
    -z), so a raw dataset pose file needs --pose-frame dataset; --frame N takes a pose the map was built from.
    CAMERA is a CAMERA JSON (iglnav info DATA --camera-json FILE writes one), a Replica cam_params.json or an
    Open3D camera JSON.

    Example: iglnav render m --frame 3 --camera cam.json --out view.png
    after iglnav info ../shared/data/7scenes-redkitchen --camera-json cam.json and
    iglnav map ../shared/data/7scenes-redkitchen --frames 0:30:3 --out m
    (a dataset pose: --pose ../shared/data/7scenes-redkitchen/frame-000010.pose.txt --pose-frame dataset)
    """
    import time

    import numpy as np

    from iglnav_geo.cli.common import check_out_file, echo, print_json
    from iglnav_geo.data.images import write_color, write_depth
    from iglnav_geo.errors import ConfigError, DataError
    from iglnav_geo.gaussians.ply import load_ply
    from iglnav_geo.geometry.camera import Camera

    mp = Path(mapdir)
    ply = mp / "map.ply" if mp.is_dir() else mp
    if not ply.is_file():
        raise DataError("map file not found", str(ply), "MAPDIR/map.ply (a 3DGS PLY) or a .ply file")
    try:
        bg = [float(x) for x in background.split(",")]
    except ValueError:
        bg = []
    if len(bg) != 3 or not all(0.0 <= x <= 1.0 for x in bg):
        raise ConfigError(f"background '{background}'", "--background", "three numbers r,g,b in [0, 1]")
    if not 0.0 <= min_alpha <= 1.0:
        raise ConfigError(f"min alpha {min_alpha}", "--min-alpha", "a number in [0, 1]")
    out_p = Path(out)
    if out_p.suffix.lower() not in (".png", ".jpg", ".jpeg"):
        raise ConfigError(f"output '{out}' has suffix '{out_p.suffix}'", "--out", "a .png (or .jpg) file name")
    dep_p = Path(depth_out) if depth_out else out_p.with_name(out_p.stem + "_depth.png")
    if dep_p.suffix.lower() != ".png":
        raise ConfigError(f"depth output '{dep_p}' is not a .png", "--depth-out", "a .png file name (16-bit)")
    if dep_p.resolve() == out_p.resolve():
        raise ConfigError("colour and depth outputs are the same file", "--depth-out", "a different file name")
    check_out_file(out_p, "--out")
    check_out_file(dep_p, "--depth-out")
    if backend == "gsplat":
        from iglnav_geo.render.gsplat_backend import available

        if not available():
            raise ConfigError("the gsplat backend needs CUDA and the gsplat package", "--backend gsplat",
                              "--backend auto, numba or torch on this machine")
    T = _render_pose(mp if mp.is_dir() else ply.parent, pose, frame, pose_frame)
    cam = Camera.from_json(camera)
    g = load_ply(ply)
    if len(g) == 0:
        raise DataError("map has no Gaussians", str(ply), "a map with at least one Gaussian")

    import torch

    from iglnav_geo.render import rasterize

    t0 = time.perf_counter()
    with torch.no_grad():
        rgb, depth, alpha, meta = rasterize(g.to_torch(), cam, torch.as_tensor(T, dtype=torch.float32),
                                            backend=backend, background=bg, depth_mode=depth_mode)
    dt = time.perf_counter() - t0
    rgb8 = (rgb.clamp(0, 1).numpy() * 255.0 + 0.5).astype(np.uint8)
    a = alpha.numpy()
    d = np.where(a >= min_alpha, depth.numpy(), 0.0).astype(np.float32)
    write_color(out_p, rgb8)
    write_depth(dep_p, d, scale=1000.0)
    valid = d > 0
    res = {
        "image": str(out_p), "depth_image": str(dep_p), "depth_scale": 1000.0, "map": str(ply),
        "camera": cam.to_dict(), "T_world_cam": T.tolist(), "backend": meta["backend"], "depth_mode": depth_mode,
        "n_gaussians": len(g),
        "n_visible": meta["n_visible"], "coverage": float((a >= min_alpha).mean()),
        "depth_range_m": [float(d[valid].min()), float(d[valid].max())] if valid.any() else None,
        "render_s": dt,
    }
    if meta["n_visible"] == 0:
        import sys

        # not an error (a pose may look away from the map), but the common cause is a pose in another world frame
        sys.stderr.write("warning: no Gaussian of the map is in view; the pose must be in the map's world (readers "
                         "gravity-align some datasets): use --frame N for a pose of the map's trajectory.txt, or "
                         "--pose-frame dataset for a raw dataset pose file\n")
    if json_out:
        print_json(res)
        return
    echo(f"Rendered {meta['n_visible']} of the map's {len(g)} Gaussians in view ({meta['backend']} backend) at "
         f"{cam.width}x{cam.height} in {dt * 1000:.0f} ms; the map covers {100 * res['coverage']:.1f}% of the image. "
         f"Wrote {out_p} and {dep_p} (depth in mm).")


def _render_pose(mapdir: Path, pose: Optional[str], frame: Optional[int], pose_frame: str):
    """The camera-to-world pose in the map's world from ``--pose`` (map or dataset frame) or ``--frame``."""
    import json

    import numpy as np

    from iglnav_geo.data import load_pose_file
    from iglnav_geo.errors import ConfigError, DataError

    if (pose is None) == (frame is None):
        raise ConfigError("give exactly one of --pose and --frame", "--pose / --frame",
                          "a pose file, or a line number of the map's trajectory.txt")
    if pose_frame not in ("map", "dataset"):
        raise ConfigError(f"unknown pose frame '{pose_frame}'", "--pose-frame", "map or dataset")
    if frame is not None:
        if pose_frame != "map":
            raise ConfigError("--frame poses are already in the map's world", "--pose-frame", "map with --frame")
        from iglnav_geo.data.poses import read_tum_trajectory

        traj = mapdir / "trajectory.txt"
        if not traj.is_file():
            raise DataError("map has no trajectory.txt", str(traj), "a map folder written by iglnav map")
        _, poses = read_tum_trajectory(traj)
        if not 0 <= frame < len(poses):
            raise ConfigError(f"--frame {frame} is not a line of the trajectory", str(traj),
                              f"0 <= N < {len(poses)} (its pose lines)")
        return poses[frame]
    T = load_pose_file(pose)
    if pose_frame == "dataset":
        cfg_file = mapdir / "config.json"
        try:
            A = np.asarray(json.loads(cfg_file.read_text())["T_world_dataset"], np.float64)
        except (OSError, ValueError, KeyError, TypeError):
            raise DataError("map does not record its world relative to the dataset's", str(cfg_file),
                            "a map written by this version of iglnav map (config.json with T_world_dataset)") from None
        if A.shape != (4, 4):
            raise DataError(f"T_world_dataset has shape {A.shape}", str(cfg_file), "a 4x4 matrix")
        T = A @ T
    return T

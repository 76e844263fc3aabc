"""``iglnav render MAPDIR --pose POSE --camera CAMERA --out IMG``: colour and depth rendered from a Gaussian map."""
from __future__ import annotations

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
    from iglnav_geo.cli.common import check_out_file, echo, print_json
    from iglnav_geo.pipelines.render_map import RenderJob, render_view

    job = RenderJob(mapdir=mapdir, camera=camera, out=out, pose=pose, frame=frame, pose_frame=pose_frame,
                    depth_out=depth_out, backend=backend, depth_mode=depth_mode, background=background,
                    min_alpha=min_alpha).validate()
    check_out_file(job.out, "--out")
    check_out_file(job.depth_path, "--depth-out")
    res = render_view(job)
    if res["n_visible"] == 0:
        import sys

        # not an error (a pose may look away from the map), but the common cause is a pose in another world frame
        sys.stderr.write("warning: no Gaussian of the map is in view; the pose must be in the map's world (readers "
                         "gravity-align some datasets): use --frame N for a pose of the map's trajectory.txt, or "
                         "--pose-frame dataset for a raw dataset pose file\n")
    if json_out:
        print_json(res)
        return
    cam = res["camera"]
    echo(f"Rendered {res['n_visible']} of the map's {res['n_gaussians']} Gaussians in view ({res['backend']} "
         f"backend) at {cam['width']}x{cam['height']} in {res['render_s'] * 1000:.0f} ms; the map covers "
         f"{100 * res['coverage']:.1f}% of the image. Wrote {res['image']} and {res['depth_image']} (depth in mm).")

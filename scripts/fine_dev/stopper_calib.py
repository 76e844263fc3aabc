"""Stopper samples on simulator episodes for calibrating its decision (issue 14): one row per (episode, agent
pose) with the F-matrix inliers, the pose check's figures (``Stopper.check``'s ``info["pose"]``) and the truth
(``goal_in_view``: within 2 m and >= 30% overlap), on the map ``eval-localization --episodes`` builds. Episodes
``generate_episodes(scene, protocol, N, seed=SEED)``, written beside OUT.

    .venv/bin/python scripts/fine_dev/stopper_calib.py builtin:apartment-7 freeview-wide 8 7 /tmp/cal/a7-wide.json \
        ['{StopperConfig fields json}']
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path


def main(scene_id: str, protocol: str, n: int, seed: int, out: str, stopper_options: dict):
    from iglnav_geo.pipelines.calibrate_stopper import stopper_samples
    from iglnav_geo.sim.episodes import generate_episodes, save_episodes
    from iglnav_geo.sim.protocols import get_protocol
    from iglnav_geo.sim.scenes import load_scene

    ep = Path(out).with_suffix(".episodes.json.gz")
    save_episodes(ep, generate_episodes(load_scene(scene_id), get_protocol(protocol), n, seed=seed,
                                        scene_id=scene_id))
    t0 = time.perf_counter()
    rows = [{**r, "protocol": protocol} for r in stopper_samples(str(ep), stopper_options=stopper_options)]
    Path(out).write_text(json.dumps({"rows": rows, "seconds": time.perf_counter() - t0}))


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), sys.argv[5],
         json.loads(sys.argv[6]) if len(sys.argv) > 6 else {})

"""The self-contained HTML report: structure, embedded images, and what a real browser shows."""
from __future__ import annotations

import base64
import re

import numpy as np
import pytest

from iglnav_geo.pipelines.report import Report
from tests._browser import chromium, open_in_browser


def _report(tmp_path):
    rng = np.random.default_rng(0)
    rep = Report("Test report", "two images and a table")
    img = rng.integers(0, 255, (40, 60, 3), dtype=np.uint8)
    rep.section("Images").image(img, "random noise").image(np.zeros((20, 30, 3), np.uint8), "black")
    rep.section("Metrics").table({"success": True, "spl": 0.8123456, "steps": 1234, "error_m": None})
    rep.section("Per episode").table([{"id": "0", "spl": 0.5}, {"id": "1", "spl": 0.25, "note": "x<y"}])
    return rep.write(tmp_path / "r.html"), img


def test_report_embeds_images_and_formats_numbers(tmp_path):
    import cv2

    path, img = _report(tmp_path)
    text = path.read_text()
    assert "<script" not in text and "http" not in text.replace("http-equiv", "")  # self-contained
    srcs = re.findall(r'src="data:image/png;base64,([^"]+)"', text)
    assert len(srcs) == 2
    dec = cv2.imdecode(np.frombuffer(base64.b64decode(srcs[0]), np.uint8), cv2.IMREAD_COLOR)[..., ::-1]
    np.testing.assert_array_equal(dec, img)                    # lossless round trip, RGB order kept
    assert ">0.8123<" in text and ">1,234<" in text and ">yes<" in text and ">-<" in text
    assert "x&lt;y" in text                                    # escaped


@pytest.mark.skipif(chromium() is None, reason="no Chromium installed (apt-get install chromium; make test does)")
def test_report_opens_in_a_real_browser(tmp_path):
    import cv2

    path, _ = _report(tmp_path)
    shot = tmp_path / "shot.png"
    seen = open_in_browser(path, screenshot=shot)
    assert [i["w"] for i in seen["images"]] == [60, 30]        # every image decoded by the browser
    assert "0.8123" in seen["text"] and "Per episode" in seen["text"]
    png = cv2.imread(str(shot))
    assert png is not None and png.shape[1] == 1280 and png.std() > 1.0


def test_keys_read_as_words_with_units():
    from iglnav_geo.pipelines.report import pretty_key

    assert pretty_key("distance_to_goal") == "distance to goal (m)"
    assert pretty_key("spl").startswith("SPL")
    assert pretty_key("goal_view_psnr_db") == "goal view PSNR (dB)"
    assert pretty_key("median_depth_error_m") == "median depth error (m)"
    assert pretty_key("seconds_per_goal") == "seconds per goal"
    assert pretty_key("stage") == "stage"


def _demo_inputs():
    rng = np.random.default_rng(1)
    img = rng.integers(0, 255, (60, 80, 3), dtype=np.uint8)
    top = rng.integers(0, 255, (300, 1400, 3), dtype=np.uint8)
    row = {"success": True, "spl": 0.91, "steps": 39, "distance_to_goal": 0.72, "geodesic_distance": 1.92,
           "path_length": 2.1, "difficulty": "easy", "agent_pose": "gt"}
    summary = {"episodes": 1, "success_rate": 1.0, "agent": "igl", "protocol": "freeview-narrow",
               "success_distance_m": 1.0}
    return img, top, row, summary


def test_demo_report_opens_with_the_summary_and_shows_units(tmp_path):
    from iglnav_geo.pipelines.demo_report import write_demo_report

    img, top, row, summary = _demo_inputs()
    lines = ["Demo in builtin:x, protocol p: agent igl drove an easy episode <fast>.", "It mapped 3 views."]
    path = write_demo_report(tmp_path / "report.html", summary=summary, episode_row=row, timings={"map_s": 1.5},
                             goal_rgb=img, final_rgb=img, topdown_rgb=top, summary_lines=lines,
                             snapshots=[("step 15: path orange, start green", img)],
                             mapping={"gaussians": 1000, "goal_view_psnr_db": 22.1},
                             config={"scene": "builtin:x", "seed": 1})
    text = path.read_text()
    body = text[text.index("<body>"):]
    assert body.index("<h2>Summary</h2>") < body.index("<h2>Goal and outcome</h2>")
    assert "drove an easy episode &lt;fast&gt;." in text and "It mapped 3 views." in text
    assert ">distance to goal (m)<" in text and ">goal view PSNR (dB)<" in text and ">path length (m)<" in text
    assert "distance_to_goal" not in text and "psnr_db" not in text
    assert re.search(r'<figure class="wide"><img [^>]*width="1400"', text)   # the top-down map at page width
    assert '<figure class="small">' in text and "step 15: path orange, start green" in text
    assert "S_a" not in text                                                 # only what a caption's image shows


@pytest.mark.skipif(chromium() is None, reason="no Chromium installed (apt-get install chromium; make test does)")
def test_demo_report_topdown_is_shown_near_its_own_size(tmp_path):
    """In a 1280 px browser the 1400 px top-down map is shown at the page's width (legend readable), not 560 px."""
    from iglnav_geo.pipelines.demo_report import write_demo_report

    img, top, row, summary = _demo_inputs()
    path = write_demo_report(tmp_path / "report.html", summary=summary, episode_row=row, timings={},
                             goal_rgb=img, final_rgb=None, topdown_rgb=top, summary_lines=["x."])
    page = path.read_text().replace(
        "</body>", "<script>window.addEventListener('load',function(){var i=document.querySelector("
                   "'figure.wide img');document.title='W'+i.getBoundingClientRect().width;});</script></body>")
    path.write_text(page)
    import subprocess

    dom = subprocess.run([chromium(), "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
                          "--window-size=1280,900", "--dump-dom", path.as_uri()], capture_output=True, text=True,
                         timeout=120).stdout
    width = float(re.search(r"<title>W([0-9.]+)</title>", dom).group(1))
    assert width > 1100, width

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

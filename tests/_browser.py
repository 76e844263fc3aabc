"""Open an HTML file in a real headless Chromium (Debian's package) and report what the browser saw.

The page is copied to a temporary folder with a small checker script appended; Chromium loads it, the script waits
for the load event and writes every image's ``naturalWidth`` and the visible text into the DOM, and
``--dump-dom`` prints that DOM. A screenshot is taken in a second run. Returns None when no browser is installed.
"""
from __future__ import annotations

import json
import re
import shutil
import subprocess
import tempfile
from pathlib import Path
from typing import Optional

_CHECK = """<script>
window.addEventListener('load', function () {
  var imgs = Array.prototype.map.call(document.images, function (i) {
    return {w: i.naturalWidth, h: i.naturalHeight, complete: i.complete, alt: i.alt}; });
  var pre = document.createElement('pre'); pre.id = 'iglnav-browser-check';
  pre.textContent = JSON.stringify({images: imgs, text: document.body.innerText});
  document.body.appendChild(pre);
});
</script>"""

_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
          "--disable-background-networking", "--disable-component-update", "--disable-sync", "--hide-scrollbars"]


def chromium() -> Optional[str]:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        p = shutil.which(name)
        if p:
            return p
    return None


def open_in_browser(html_path: Path, screenshot: Optional[Path] = None, timeout: float = 120.0) -> Optional[dict]:
    exe = chromium()
    if exe is None:
        return None
    with tempfile.TemporaryDirectory() as td:
        page = Path(td) / "page.html"
        text = Path(html_path).read_text()
        page.write_text(text.replace("</body>", _CHECK + "</body>") if "</body>" in text else text + _CHECK)
        common = _FLAGS + [f"--user-data-dir={td}/profile", "--virtual-time-budget=5000"]
        out = subprocess.run([exe, *common, "--dump-dom", page.as_uri()], capture_output=True, text=True,
                             timeout=timeout)
        m = re.search(r'<pre id="iglnav-browser-check">(.*?)</pre>', out.stdout, re.S)
        if m is None:
            raise AssertionError(f"the browser did not run the check (rc {out.returncode}): {out.stderr[-2000:]}")
        import html as _html

        result = json.loads(_html.unescape(m.group(1)))
        if screenshot is not None:
            subprocess.run([exe, *common, f"--screenshot={screenshot}", "--window-size=1280,1800", page.as_uri()],
                           capture_output=True, text=True, timeout=timeout)
        return result

"""report.html of an analysis and of a campaign: self-contained, and what a browser shows.

The browser checks open the page in headless Chromium (Debian's ``chromium``, which
.ci/run installs): every image must have loaded (counted by a small script added to a
copy of the page, read back from the dumped DOM) and the screenshot must not be blank.
Without chromium the browser tests are skipped, except in CI (PTV_CI or CI set), where
they fail.
"""

import json
import os
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from _figure_scene import analysis
from ptv.report import render_report, write_campaign_report, write_report

CHROMIUM = shutil.which("chromium") or ("/usr/bin/chromium" if Path("/usr/bin/chromium").exists() else None)
IN_CI = bool(os.environ.get("PTV_CI") or os.environ.get("CI"))

_COUNT_IMAGES = """
<script>
window.addEventListener("load", function () {
  var imgs = Array.from(document.images);
  var ok = imgs.filter(function (i) { return i.complete && i.naturalWidth > 0; }).length;
  var d = document.createElement("div");
  d.id = "ptv-test-images";
  d.textContent = ok + "/" + imgs.length + "/" + document.body.innerText.trim().length;
  document.body.appendChild(d);
});
</script>
"""


def _chromium(tmp_path, *args):
    if CHROMIUM is None:
        if IN_CI:
            pytest.fail("chromium is missing in CI (.ci/run installs Debian's chromium)")
        pytest.skip("chromium not installed (apt-get install chromium)")
    cmd = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
           "--disable-background-networking", "--disable-component-update", "--disable-sync",
           "--disable-extensions", "--hide-scrollbars", f"--user-data-dir={tmp_path / 'chromium-profile'}", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=120)


def _browser_check(page, tmp_path, *, n_images):
    """Open ``page`` in headless Chromium: the loaded images, the text length, and a screenshot."""
    probe = tmp_path / ("probe_" + page.name)
    probe.write_text(page.read_text(encoding="utf-8").replace("</body>", _COUNT_IMAGES + "</body>"),
                     encoding="utf-8")
    run = _chromium(tmp_path, "--virtual-time-budget=10000", "--dump-dom", probe.as_uri())
    m = re.search(r'id="ptv-test-images">(\d+)/(\d+)/(\d+)<', run.stdout)
    assert m, f"no image count in the dumped DOM; chromium said: {run.stderr[-2000:]}"
    loaded, total, text = map(int, m.groups())
    assert total == n_images and loaded == total, (loaded, total)
    assert text > 200  # the page has its text (tables, captions)
    shot = tmp_path / (page.stem + ".png")
    run = _chromium(tmp_path, f"--screenshot={shot}", "--window-size=1200,2400", page.as_uri())
    assert shot.is_file(), run.stderr[-2000:]
    from PIL import Image

    rgb = np.asarray(Image.open(shot).convert("RGB"), float)
    # not blank: a white page has std ~0; text, tables and figures give tens of counts
    assert rgb.std() > 15
    assert (rgb.sum(axis=2) < 300).mean() > 0.005  # dark pixels: text and figure lines
    return shot


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    out = tmp_path_factory.mktemp("analysis") / "pair"
    analysis(2).save(out)
    return out


def test_analysis_report_is_self_contained(saved):
    text = (saved / "report.html").read_text(encoding="utf-8")
    figures = sorted(p.name for p in (saved / "figures").glob("*.png"))
    assert {"cell_view.png", "flow_map.png", "gap_flow.png", "orbits.png"} <= set(figures)
    # every figure embedded, none linked; nothing from the network
    assert text.count('src="data:image/png;base64,') == len(figures)
    assert not re.search(r'(src|href)="(https?:)?//', text)
    assert "<script" not in text
    # the notes at the top (escaped), before the summary table
    assert text.index("a note &lt;for&gt; the reader &amp; its escaping") < text.index("<h2>Summary</h2>")
    # the key numbers, the orbit periods, the acquisition with its sources, the timings
    assert "46 ms &plusmn; 2 ms" in text
    assert "45 ms" in text and "47 ms" in text
    assert re.search(r"<td>fps</td><td[^>]*>1000 frames/s</td><td>argument</td>", text)
    assert re.search(r"<td>um_per_px</td><td[^>]*>0.25 um/px</td><td>sidecar</td>", text)
    assert "<td>detect</td>" in text
    # the captions the run gave, in its reading order: the cells as seen first
    assert text.index("cell_view.png") < text.index("flow_map.png") < text.index("orbits.png")


def test_analysis_report_in_a_browser(saved, tmp_path):
    n = len(list((saved / "figures").glob("*.png")))
    shot = _browser_check(saved / "report.html", tmp_path, n_images=n)
    assert shot.stat().st_size > 10_000


def test_warnings_come_first():
    s = {"n_frames": 10, "scene": "no cells", "notes": ["a note"],
         "warnings": ["no acquisition frame rate given: using the container's 30 frames/s"]}
    text = render_report(s)
    assert text.index("container&#x27;s 30 frames/s") < text.index("a note") < text.index("<h2>Summary</h2>")


def test_report_without_figures_still_opens():
    s = {"n_frames": 10, "fps": 100.0, "um_per_px": 0.2, "cells": [], "v_rbc_mm_s": None, "d_rbc_um": None,
         "orbits": [], "period_s": None, "scene": "no cells", "notes": [], "timings_s": {}}
    text = render_report(s)
    assert "No notes or warnings" in text and "&ndash; (no orbit)" in text
    assert text.startswith("<!DOCTYPE html>") and text.rstrip().endswith("</html>")


def test_write_report_reads_a_saved_directory(saved, tmp_path):
    copy = tmp_path / "copy"
    shutil.copytree(saved, copy)
    (copy / "report.html").unlink()
    path = write_report(copy)
    assert path.read_text(encoding="utf-8").count("data:image/png;base64,") == len(list((copy / "figures").glob("*.png")))


def _campaign(tmp_path, saved):
    """A campaign folder as ptv batch writes it (DESIGN.md): two videos ok, one failed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ptv import plot

    out = tmp_path / "campaign"
    out.mkdir()
    for name in ("a", "b"):
        shutil.copytree(saved, out / name)
    rows = [
        {"video": "videos/a.avi", "status": "ok", "reason": None, "cached": False, "output": "a", "n_frames": 80,
         "scene": "pair", "n_cells": 2, "v_rbc_mm_s": 0.375, "d_rbc_um": 8.0, "period_s": 0.040,
         "period_stderr_s": 0.002, "n_orbits": 3, "speed_group": "slow"},
        {"video": "videos/b.avi", "status": "ok", "reason": None, "cached": True, "output": str(out / "b"),
         "n_frames": 80, "scene": "pair", "n_cells": 2, "v_rbc_mm_s": 0.375, "d_rbc_um": 12.0, "period_s": 0.055,
         "period_stderr_s": 0.003, "n_orbits": 2, "speed_group": "slow"},
        {"video": "videos/c.avi", "status": "failed", "reason": "fps is unknown: pass --fps", "cached": False,
         "output": None, "n_frames": np.nan, "scene": None, "n_cells": np.nan, "v_rbc_mm_s": np.nan,
         "d_rbc_um": np.nan, "period_s": np.nan, "period_stderr_s": np.nan, "n_orbits": np.nan,
         "speed_group": "fast"},
    ]
    pd.DataFrame(rows).to_parquet(out / "campaign.parquet", index=False)
    (out / "campaign.json").write_text(json.dumps({
        "n_videos": 3, "n_ok": 2, "n_failed": 1, "ptv_version": "0.1.0",
        "period_law": {"v_t_mm_s": 0.61, "v_t_stderr_mm_s": 0.04, "n_videos": 2}, "groups": []}))
    (out / "figures").mkdir()
    ax = plot.period_law([8.0, 12.0], [0.040, 0.055], T_err_s=[0.002, 0.003])
    ax.figure.savefig(out / "figures" / "period_law.png", dpi=80)
    plt.close(ax.figure)
    return out


def test_campaign_report(saved, tmp_path):
    out = _campaign(tmp_path, saved)
    path = write_campaign_report(out)
    assert path == out / "report.html"
    text = path.read_text(encoding="utf-8")
    # the T(d) figure and one thumbnail per video with figures, all embedded
    assert text.count('src="data:image/png;base64,') == 3
    assert not re.search(r'(src|href)="(https?:)?//', text)
    # a row per video: links to the videos' own reports, the failure and its reason at the top
    assert '<a href="a/report.html">videos/a.avi</a>' in text and '<a href="b/report.html">' in text
    assert text.index("fps is unknown: pass --fps") < text.index("<h2>Videos</h2>")
    assert "v<sub>t</sub> = 0.61" in text and "40 ms &plusmn; 2 ms" in text
    assert "<th>speed_group</th>" in text and "(cached)" in text
    _browser_check(path, tmp_path, n_images=3)


def test_a_warning_is_shown_once():
    # the pipeline lists every warning among the notes too (summary.json's "notes" is the
    # whole record); the report shows it under Warnings only
    w = "d_rbc_um 5.5 um ends at the outline of the leading croissant"
    text = render_report({"n_frames": 10, "scene": "pair", "notes": [w, "a note"], "warnings": [w]})
    assert text.count(w) == 1 and text.index(w) < text.index("a note")

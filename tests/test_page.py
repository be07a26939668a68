"""The results page: written by every run, rebuilt without rerunning, and checked in a real
browser (headless Chromium): it loads with no console error, the scorecard has its rows, and every
image loads. The browser test is skipped where no Chromium is installed (`apt-get install chromium`)."""
import json
import re
import shutil
import subprocess

import pytest

import run_eval
from evaluation import report

CHROMIUM = next((shutil.which(n) for n in ("chromium", "chromium-browser", "google-chrome") if shutil.which(n)), None)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("page") / "out"
    assert run_eval.main(["--scenarios", "flat_straight", "speed_bumps", "--detector", "oracle", "--pose", "gt", "fixed",
                          "--detector-arg", "pose_noise_pitch_deg=0.5", "--seeds", "2", "--max-steps", "30",
                          "--out", str(out)]) == 0
    return out


def test_every_run_writes_a_page_that_needs_no_network(run):
    html = (run / "index.html").read_text()
    assert html.count("<tr class=\"pose-") == 4  # the scorecard: 2 scenarios x 2 pose sources
    srcs = re.findall(r'<img[^>]+src="([^"]+)"', html)
    assert any(s.startswith("gallery/") for s in srcs) and any(s.startswith("plots/") for s in srcs)
    assert all((run / s).is_file() for s in srcs)
    assert not re.search(r'(src|href)="(https?:)?//', html)  # nothing from the network
    assert "python run_eval.py" in html and "--seeds 2" in html
    assert "jpeg_base64" not in (run / "results.json").read_text()  # the images live in gallery/, once


def test_the_report_rebuilds_the_page_from_the_episodes(run):
    before = (run / "index.html").read_bytes()
    (run / "index.html").unlink()
    assert report.main([str(run)]) == 0
    assert (run / "index.html").read_bytes() == before
    assert report.main([str(run / "nothing")]) == 2


@pytest.mark.skipif(CHROMIUM is None, reason="no Chromium installed (apt-get install chromium)")
def test_the_page_loads_in_a_real_browser(run):
    dom = subprocess.run([CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--virtual-time-budget=10000",
                          "--dump-dom", (run / "index.html").as_uri()], capture_output=True, text=True, timeout=120).stdout
    m = re.search(r'<pre id="page-selftest"[^>]*>(.*?)</pre>', dom, re.S)
    assert m, "the page's load handler did not run"
    report_ = json.loads(m.group(1).replace("&quot;", '"'))
    assert report_["errors"] == []
    assert report_["scorecard_rows"] == 4
    assert report_["images"] >= 4 and report_["broken"] == []


@pytest.mark.skipif(CHROMIUM is None, reason="no Chromium installed (apt-get install chromium)")
def test_the_browser_check_sees_a_missing_image(run, tmp_path):
    copy = tmp_path / "copy"
    shutil.copytree(run, copy)
    # one image the page shows (the gallery folder also holds moments the page does not show)
    shown = re.findall(r'<img[^>]+src="(gallery/[^"]+)"', (copy / "index.html").read_text())
    (copy / shown[0]).unlink()
    dom = subprocess.run([CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--virtual-time-budget=10000",
                          "--dump-dom", (copy / "index.html").as_uri()], capture_output=True, text=True, timeout=120).stdout
    report_ = json.loads(re.search(r'<pre id="page-selftest"[^>]*>(.*?)</pre>', dom, re.S).group(1).replace("&quot;", '"'))
    assert len(report_["broken"]) == 1


@pytest.mark.skipif(CHROMIUM is None, reason="no Chromium installed (apt-get install chromium)")
@pytest.mark.parametrize("width", [1400, 700])
def test_a_wide_scorecard_scrolls_inside_its_box_and_the_page_fits_the_window(run, width):
    """At 1400 px (the width where a hard-suite scorecard once ran off the page, hiding "diff vs gt")
    and at 700 px (narrower than the table) the page is no wider than the window: the scorecard
    scrolls inside its box, with the header row sticky."""
    dom = subprocess.run([CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--virtual-time-budget=10000",
                          f"--window-size={width},900", "--dump-dom", (run / "index.html").as_uri()],
                         capture_output=True, text=True, timeout=120).stdout
    r = json.loads(re.search(r'<pre id="page-selftest"[^>]*>(.*?)</pre>', dom, re.S).group(1).replace("&quot;", '"'))
    assert r["page_width"] <= r["window_width"], r
    assert r["scorecard_box_width"] <= r["window_width"] and r["header_position"] == "sticky", r
    if width == 700:
        assert r["scorecard_width"] > r["scorecard_box_width"], r  # the table is wider: it scrolls in its box

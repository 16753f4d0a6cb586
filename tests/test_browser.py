"""The report renders in a real headless browser (Debian's chromium): the screenshot is not
blank, the headline box and the figures are painted.

Not part of `make test` (CI has no browser by default): it runs only when selected with
`pytest -m browser` (`make browser-test` installs chromium when missing, then runs it).
"""

from __future__ import annotations

import os
import shutil
import subprocess

import numpy as np
import pytest

pytestmark = pytest.mark.browser

CHROMIUM_FLAGS = (
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--hide-scrollbars",
)


@pytest.fixture(autouse=True)
def _only_when_selected(request):
    if "browser" not in (request.config.getoption("markexpr", "") or ""):
        pytest.skip("browser test: run with `pytest -m browser` (make browser-test)")


def chromium() -> str:
    path = os.environ.get("FGLOC_CHROMIUM") or shutil.which("chromium") or shutil.which("chromium-browser")
    assert path, "chromium not found: apt-get install -y chromium (make browser-test does it)"
    return path


def screenshot(html_path, png_path, tmp_path, size=(1400, 3000)) -> np.ndarray:
    """Render `html_path` with a fresh profile; the screenshot as an H x W x 3 float array (0..1)."""
    from matplotlib.image import imread

    profile = tmp_path / "profile"
    profile.mkdir()
    cmd = [chromium(), *CHROMIUM_FLAGS, f"--user-data-dir={profile}", f"--screenshot={png_path}",
           f"--window-size={size[0]},{size[1]}", html_path.resolve().as_uri()]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=180)
    assert png_path.exists(), proc.stderr[-2000:]
    return imread(png_path)[..., :3]


def test_report_renders_in_chromium(tmp_path):
    from test_report import _case

    from fgloc.eval import evaluate_trajectory
    from fgloc.eval.report import write_report
    from fgloc.types import Trajectory

    gt, estimates, grid = _case()
    cov = np.zeros((len(gt), 6, 6))
    cov[:, 0, 0], cov[:, 1, 1], cov[:, 5, 5] = 1e-4, 4e-4, 1e-3
    estimates["fg-online"] = Trajectory(estimates["fg-batch"].stamps_ns, estimates["fg-batch"].poses, cov)
    evaluations = {name: evaluate_trajectory(gt, est) for name, est in estimates.items()}
    timings = {name: {"median_update_ms": 1.0 + i, "p99_update_ms": 3.0 + i, "wall_s": 2.0, "realtime_factor": 20.0,
                      "peak_rss_mb": 150.0} for i, name in enumerate(estimates)}
    index = write_report(tmp_path / "rep", groundtruth=gt, estimates=estimates, evaluations=evaluations, grid=grid,
                         title="browser check", config={"methods": {"ekf": {"method": "ekf"}}}, timings=timings)
    image = screenshot(index, tmp_path / "shot.png", tmp_path)
    assert image.shape[:2] == (3000, 1400)
    grey = image.mean(axis=2)
    assert grey.std() > 0.05, "the screenshot is (nearly) uniform: the page did not render"
    assert (grey < 0.9).mean() > 0.02, "almost no ink on the page"
    # the headline box (background #f4f8fc) is painted within the first screen
    box = np.all(np.abs(image[:900] - np.array([0xF4, 0xF8, 0xFC]) / 255) < 0.01, axis=2)
    assert box.sum() > 20_000, "no headline box on the first screen"
    # the figures are painted: the lower half has plotted content, not a blank page
    assert (grey[1500:] < 0.9).mean() > 0.01

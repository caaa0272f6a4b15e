"""The safety report in a real headless browser (Debian's Chromium driven by selenium).

The main job's report shape (studies/default.toml: the 5 × 5 K1 × K2 grid against random
target maneuvers, worst engagements, hold-out; sensitivities left out) with small sample
counts and a short flight, rendered at 1024 and 1920 px: the page never scrolls sideways (wide tables
scroll inside their own box), every image loads, and the verdict box is on the first
screen.  Screenshots of the first screen are saved under ``$PYTEST_ARTIFACTS`` (default
``tests/artifacts/``, git-ignored).  Skips with the reason when no Chromium is installed
(``.ci/run`` installs it from the Debian packages; nothing downloads a browser).
"""

from __future__ import annotations

import os
import re
import shutil
from pathlib import Path

import pytest

from jaxguide import cli
from jaxguide.analysis import report

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
DRIVER = shutil.which("chromedriver")
ROOT = Path(__file__).resolve().parents[1]
ARTIFACTS = Path(os.environ.get("PYTEST_ARTIFACTS", ROOT / "tests" / "artifacts"))
WIDTHS = (1024, 1920)

needs_browser = pytest.mark.skipif(
    CHROMIUM is None or DRIVER is None,
    reason="no Chromium / chromedriver installed (apt-get install chromium chromium-driver; "
           ".ci/run does)")


def _small_default_study(path: Path) -> Path:
    """studies/default.toml with 2 samples per cell and 40 s of flight (same grid and inputs;
    long enough to settle, else no cell is recommended)."""
    text = (ROOT / "studies" / "default.toml").read_text()
    text = re.sub(r"(?m)^samples = \d+", "samples = 2", text)
    text = re.sub(r"(?m)^tf = [0-9.]+", "tf = 40.0", text)
    text = re.sub(r"(?m)^chunk = \d+", "chunk = 64", text)
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def report_html(tmp_path_factory) -> Path:
    base = tmp_path_factory.mktemp("browser_report")
    study = _small_default_study(base / "default_small.toml")
    run = base / "run"
    assert cli.main(["sweep", str(study), "--out", str(run), "--quiet"]) == 0
    # the sections of the main job's report; sensitivities off (their compile is the slow part)
    res = report.build_report(run, base / "report", worst=5, holdout=8, conv_samples=1,
                              holdout_cells=1, sensitivities=False, progress=None)
    return Path(res["files"]["html"])


def test_report_opens_with_the_verdict(report_html):
    """Summary box, then contents, then the numbers; provenance last, collapsed."""
    text = report_html.read_text()
    order = [text.index(k) for k in ('id="summary"', '<nav class="toc">',
                                     '<section id="sec-violation-probability">',
                                     '<details id="sec-study-and-provenance">')]
    assert order == sorted(order)
    box = text[order[0]:order[1]]
    for words in ("Failure rate", "failures = violations + non-finite", "Recommended gains",
                  "hold-out", "Steady-state bound", "Worst engagement", "jaxguide rerun ",
                  "the paper&#39;s K2 condition, Δ̄"):
        assert words in box, words
    assert text.rindex("<details") > text.rindex("<section")   # provenance is the last section


@pytest.fixture(scope="module")
def browser():
    webdriver = pytest.importorskip("selenium.webdriver")
    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for flag in ("--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update",
                 "--disable-sync", "--hide-scrollbars"):
        opts.add_argument(flag)
    # the Debian driver, by path: selenium's manager never looks for (or downloads) one
    drv = webdriver.Chrome(options=opts, service=webdriver.ChromeService(executable_path=DRIVER))
    yield drv
    drv.quit()


def _set_viewport(drv, width: int, height: int = 900) -> None:
    """Resize the window so that the *viewport* is width × height CSS pixels."""
    drv.set_window_size(width, height)
    inner = drv.execute_script("return [window.innerWidth, window.innerHeight]")
    drv.set_window_size(2 * width - inner[0], 2 * height - inner[1])


@needs_browser
@pytest.mark.parametrize("width", WIDTHS)
def test_report_fits_and_loads_in_a_browser(report_html, browser, width):
    _set_viewport(browser, width)
    browser.get(report_html.as_uri())
    assert browser.execute_script("return window.innerWidth") == width
    page = browser.execute_script(
        "return [document.documentElement.scrollWidth, document.documentElement.clientWidth]")
    assert page[0] <= page[1], f"page scrolls sideways at {width} px: {page}"
    imgs = browser.execute_script(
        "return Array.from(document.images).map(i => [i.complete, i.naturalWidth, "
        "i.getBoundingClientRect().right])")
    assert len(imgs) >= 10
    for complete, natural, right in imgs:
        assert complete and natural > 0           # loaded and decoded
        assert right <= width                     # scaled to the column
    # a wide table scrolls in its own box instead of the page
    boxes = browser.execute_script(
        "return Array.from(document.querySelectorAll('.scroll')).map(d => "
        "[d.scrollWidth, d.clientWidth, getComputedStyle(d).overflowX])")
    assert boxes and all(ov == "auto" for _, _, ov in boxes)
    # the verdict is on the first screen, before the table of contents
    top = browser.execute_script(
        "return [document.getElementById('summary').getBoundingClientRect().top, "
        "document.querySelector('nav.toc').getBoundingClientRect().top]")
    assert 0 <= top[0] < 900 and top[0] < top[1]
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    shot = ARTIFACTS / f"report_first_screen_{width}.png"
    assert browser.save_screenshot(str(shot)) and shot.stat().st_size > 10_000


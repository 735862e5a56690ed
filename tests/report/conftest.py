"""Reading a report as a person does: in headless Chromium at a given window width.

:func:`read_page` loads ``report.html`` and measures, in CSS pixels, what a reader sees: the
smallest HTML text, the smallest text inside every figure (the figure's smallest text in points,
recorded in its PNG by :func:`agvtrack.report.figures.save_figure`, at the size the page shows
the image), and every table against the box that holds it. The fixture ``browser`` drives
Debian's chromium with selenium, and skips with a message where either is missing.

Set ``AGVTRACK_SCREENSHOTS`` to a folder to keep a full-page screenshot of every page read.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from agvtrack.report.figures import SMALLEST_TEXT_KEY

CHROMIUM = Path("/usr/bin/chromium")
CHROMEDRIVER = Path("/usr/bin/chromedriver")
#: The smallest text a reader should meet at 1280 px [CSS px].
SMALLEST_READABLE_PX = 9.0

#: Every element with text of its own: its font size [px] and a few words of the text.
_HTML_TEXT_SIZES = """
const out = [];
const walker = document.createTreeWalker(document.body, NodeFilter.SHOW_TEXT);
for (let node = walker.nextNode(); node; node = walker.nextNode()) {
  const text = node.textContent.trim();
  const element = node.parentElement;
  if (!text || !element || !element.getClientRects().length) continue;
  const style = getComputedStyle(element);
  if (style.visibility === 'hidden' || style.display === 'none') continue;
  out.push([parseFloat(style.fontSize), text.slice(0, 40), element.tagName]);
}
return out;
"""
#: Every table: its width, the width its scroll box shows, the box's full width, and whether
#: it sits in a scroll box at all.
_TABLE_FITS = """
return Array.from(document.querySelectorAll('table')).map(t => {
  const box = t.parentElement;
  const scrolls = box.classList.contains('table-wrap');
  return [t.getBoundingClientRect().width, box.clientWidth, box.scrollWidth, scrolls,
          (t.caption ? t.caption.textContent : '').slice(0, 60)];
});
"""
_IMAGES = """
return Array.from(document.images).map(i => [i.getAttribute('src'), i.complete,
  i.naturalWidth, i.getBoundingClientRect().width]);
"""


@dataclass
class Page:
    """What :func:`read_page` measured on one report at one window width."""

    width: int
    client_width: int
    scroll_width: int
    #: (font size [px], text, tag) of every visible piece of HTML text
    html_text: list[tuple[float, str, str]]
    #: (src, loaded, natural width [px], shown width [px], smallest text shown [px] or None)
    images: list[tuple[str, bool, int, float, float | None]]
    #: (table width, box client width, box scroll width, in a scroll box, caption) [px]
    tables: list[tuple[float, int, int, bool, str]]
    severe_console: list[Any]

    def small_html_text(self, limit: float = SMALLEST_READABLE_PX) -> list[tuple[float, str, str]]:
        return [entry for entry in self.html_text if entry[0] < limit]

    def small_figure_text(self, limit: float = SMALLEST_READABLE_PX) -> list[tuple[str, Any]]:
        """Figures whose smallest text is shown below ``limit`` px, or that do not say."""
        return [
            (src, shown_px)
            for src, _, _, _, shown_px in self.images
            if shown_px is None or shown_px < limit
        ]

    def cut_tables(self) -> list[tuple[float, int, int, bool, str]]:
        """Tables a reader cannot see whole: wider than their box, unless the box scrolls and
        its scroll width holds the table (then a scroll bar shows the rest)."""
        cut = []
        for entry in self.tables:
            width, client, scroll, scrolls, _ = entry
            fits = width <= client + 0.5
            if not fits and not (scrolls and width <= scroll + 0.5):
                cut.append(entry)
        return cut


def _figure_text_px(path: Path, natural: int, shown: float) -> float | None:
    """The smallest text of a PNG figure at the width the page shows it [CSS px]."""
    from PIL import Image

    with Image.open(path) as image:
        image.load()
        points = image.text.get(SMALLEST_TEXT_KEY)
        dpi = image.info.get("dpi", (72.0, 72.0))[0]
    if points is None or natural <= 0:
        return None
    return float(points) * dpi / 72.0 * shown / natural


def read_page(driver: Any, html: Path, width: int, screenshot: str = "") -> Page:
    """Load ``html`` in a window ``width`` px wide and measure it (see the module docstring)."""
    driver.set_window_size(width, 1000)
    driver.get(html.as_uri())
    driver.execute_script("window.scrollTo(0, document.body.scrollHeight)")  # load every image
    images = [
        (src, complete, natural, shown, _figure_text_px(html.parent / src, natural, shown))
        for src, complete, natural, shown in driver.execute_script(_IMAGES)
    ]
    page = Page(
        width=width,
        client_width=driver.execute_script("return document.documentElement.clientWidth"),
        scroll_width=driver.execute_script("return document.documentElement.scrollWidth"),
        html_text=[tuple(entry) for entry in driver.execute_script(_HTML_TEXT_SIZES)],
        images=images,
        tables=[tuple(entry) for entry in driver.execute_script(_TABLE_FITS)],
        severe_console=[e for e in driver.get_log("browser") if e["level"] == "SEVERE"],
    )
    folder = os.environ.get("AGVTRACK_SCREENSHOTS")
    if folder and screenshot:
        height = driver.execute_script("return document.documentElement.scrollHeight")
        driver.set_window_size(width, min(height + 150, 20000))
        Path(folder).mkdir(parents=True, exist_ok=True)
        driver.save_screenshot(str(Path(folder) / f"{screenshot}_{width}.png"))
    return page


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    """A headless Chromium driven by selenium (skipped where either is missing)."""
    if not (CHROMIUM.is_file() and CHROMEDRIVER.is_file()):
        pytest.skip(f"browser test needs Debian's chromium and chromedriver ({CHROMIUM})")
    webdriver = pytest.importorskip(
        "selenium.webdriver", reason="browser test needs selenium (pip install selenium)"
    )
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    for flag in (
        "--headless=new",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-dev-shm-usage",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--no-first-run",
        "--window-size=1280,900",
    ):
        options.add_argument(flag)
    profile = tempfile.mkdtemp(prefix="agvtrack-chromium-")
    options.add_argument(f"--user-data-dir={profile}")
    options.binary_location = str(CHROMIUM)
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(service=Service(str(CHROMEDRIVER)), options=options)
    try:
        yield driver
    finally:
        driver.quit()
        shutil.rmtree(profile, ignore_errors=True)


@pytest.fixture
def page_reader(browser: Any):  # noqa: ANN201
    """``read(html, width, screenshot="")`` → :class:`Page`, in the module's browser."""

    def read(html: Path, width: int, screenshot: str = "") -> Page:
        return read_page(browser, html, width, screenshot)

    return read

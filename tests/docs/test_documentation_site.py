"""Issue 35 item 1: the README stays short and the documentation site builds from docs/ in strict mode (a
broken link, anchor or API reference fails), renders in headless Chromium (Debian's package, which CI
installs), and every Python snippet of the README and the docs runs."""
import re
import shutil
import subprocess
import sys
from html.parser import HTMLParser
from pathlib import Path
from urllib.parse import unquote, urlparse

import numpy as np
import pytest
import tiers

ROOT = Path(__file__).resolve().parents[2]
README_LINES_MAX = 300


def test_the_readme_stays_short():
    lines = (ROOT / "README.md").read_text().splitlines()
    assert len(lines) <= README_LINES_MAX, f"README.md has {len(lines)} lines: move reference text into docs/"


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    """The site, built strict into a folder of the test's own."""
    folder = tmp_path_factory.mktemp("site")
    done = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--quiet", "-f", str(ROOT / "mkdocs.yml"),
                           "-d", str(folder)], capture_output=True, text=True, cwd=ROOT,
                          env={**__import__("os").environ, "NO_MKDOCS_2_WARNING": "1"})
    assert done.returncode == 0, done.stdout + done.stderr
    return folder


def test_the_site_builds_strict_with_every_page_and_the_api_reference(site):
    pages = {p.relative_to(site).as_posix() for p in site.rglob("index.html")}
    for page in ("index.html", "commands/index.html", "scenarios/index.html", "sweeps/index.html",
                 "python-api/index.html", "fmus/index.html", "c-hosts/index.html", "conform/index.html",
                 "control/index.html", "reliability/index.html"):
        assert page in pages, sorted(pages)
    api = (site / "python-api" / "index.html").read_text()
    # the reference is made from the docstrings (mkdocstrings), not written by hand
    assert 'id="asmc_cosim.orchestrator.api.run_scenario"' in api and "Run one variant" in api
    front = re.sub(r"<[^>]+>", "", (site / "index.html").read_text())  # the text, without the highlighting
    assert "asmc-cosim compare scenarios/paper-constant.toml" in front  # the README is the front page


class _Assets(HTMLParser):
    """Every local file a page loads: stylesheets, scripts and images."""

    def __init__(self) -> None:
        super().__init__()
        self.found: list[str] = []

    def handle_starttag(self, tag, attrs) -> None:
        attrs = dict(attrs)
        if tag in ("img", "script") and attrs.get("src"):
            self.found.append(attrs["src"])
        if tag == "link" and attrs.get("rel") == "stylesheet" and attrs.get("href"):
            self.found.append(attrs["href"])


def chromium() -> str:
    found = shutil.which("chromium") or shutil.which("chromium-browser")
    if found is None:
        message = "no chromium on this machine (Debian: apt-get install chromium; .ci/run installs it)"
        if tiers.in_ci():
            pytest.fail(f"CI=true: {message}", pytrace=False)
        pytest.skip(message)
    return found


@pytest.mark.parametrize("page, text", [("index.html", "Quick start"),
                                        ("python-api/index.html", "compare_scenario")])
def test_the_front_page_and_a_reference_page_render_in_headless_chromium(site, tmp_path, page, text):
    browser = chromium()
    path = site / page
    parser = _Assets()
    parser.feed(path.read_text())
    local = [unquote(urlparse(a).path) for a in parser.found if not urlparse(a).scheme]
    missing = [a for a in local if not (path.parent / a).resolve().is_file()]
    assert local and not missing, f"{page} loads files the site does not have: {missing}"
    flags = ["--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars", "--window-size=1280,900"]
    dom = subprocess.run([browser, *flags, "--dump-dom", path.as_uri()], capture_output=True, text=True, timeout=120)
    assert dom.returncode == 0 and text in dom.stdout, dom.stderr[-2000:]
    shot = tmp_path / "page.png"
    done = subprocess.run([browser, *flags, f"--screenshot={shot}", path.as_uri()], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0 and shot.is_file(), done.stderr[-2000:]
    from PIL import Image
    with Image.open(shot) as image:
        grey = np.asarray(image.convert("L"))
    assert grey.shape == (900, 1280)
    # styled, with text: the theme's header bar is dark, the page body light, and many shades of text
    assert grey[:40].mean() < 150 and grey[200:].mean() > 200 and len(np.unique(grey)) > 50


def python_snippets() -> list[tuple[str, str]]:
    """(where, code) of every ```python block of the README and docs/*.md, in reading order."""
    found = []
    for path in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        for k, code in enumerate(re.findall(r"^```python\n(.*?)^```", path.read_text(), flags=re.S | re.M)):
            found.append((f"{path.relative_to(ROOT)} block {k + 1}", code))
    return found


@pytest.mark.slow
def test_every_python_snippet_of_the_docs_runs(tmp_path):
    """Each in a fresh Python, in a folder with the repository's scenarios; in the order a reader meets
    them in the page order below (docs/fmus.md builds the FMUs docs/other-tools.md then loads)."""
    tiers.require_extra("ecospy")
    (tmp_path / "scenarios").symlink_to(ROOT / "scenarios")
    order = ["README.md", "docs/python-api.md", "docs/fmi.md", "docs/fmus.md", "docs/other-tools.md"]
    snippets = sorted(python_snippets(), key=lambda s: order.index(s[0].split(" block")[0])
                      if s[0].split(" block")[0] in order else len(order))
    assert len(snippets) >= 6, snippets
    for where, code in snippets:
        done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path,
                              timeout=600)
        assert done.returncode == 0, f"{where} fails:\n{code}\n{done.stderr[-3000:]}"

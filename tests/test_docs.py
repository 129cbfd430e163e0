"""The docs site (issue 31), checked as a reader would: it builds under --strict, works offline, holds the pages
in a newcomer's order and an API page per public module; three pages open in headless Chromium (Debian's) without
a console error, search answers offline, and the screenshots are kept in docs/figures/. The quickstart's commands
run (at small sizes), so the page cannot go stale; the README stays a front door into the site."""

import html.parser
import os
import pathlib
import re
import shlex
import subprocess
import sys
import threading

import numpy as np
import pytest
from browser import chromium, console_errors

REPO = pathlib.Path(__file__).resolve().parents[1]
DOCS = REPO / "docs"
FIGURES = DOCS / "figures"

# The order: install, quickstart, training, transfer, own objects, robot (and its runtimes), ROS 2 and
# RealSense, GG-CNN, reliability, the paper, benchmarks, design notes; then the API reference.
PAGES = ["index.md", "install.md", "quickstart.md", "training.md", "transfer.md", "own-objects.md", "robot.md",
         "runtimes.md", "ros-realsense.md", "from-ggcnn.md", "reliability.md", "paper.md", "results.md",
         "real-crops.md", "benchmarks.md", "layout.md", "design-notes.md"]
# Every public module the docs name, with one member that must be rendered from its docstring.
API = {"detect": "GraspDetector", "checkpoint": "read_checkpoint", "transfer": "load_pretrained",
       "paths": "flatten", "pretrained": "get", "models": None, "models.registry": "build", "data": None,
       "data.cornell": "CornellReader", "training": None, "training.config": "TrainConfig", "training.loop": "fit",
       "robot": None, "robot.chain": "pixel_grasp_in_base", "export": "export_checkpoint",
       "export_runtime": "load_export", "ros": None, "ros.pipeline": "process_messages", "frames": "InputSpec",
       "decode": None, "grasp": None, "realsense": None, "torch": None, "sim": None, "label.store": None,
       "commands.pretrain": None, "commands.predict": None}


def _build(out: pathlib.Path) -> subprocess.CompletedProcess:
    pytest.importorskip("mkdocs", reason="the docs extra is not installed: pip install -e '.[docs]'")
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    return subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(out)], cwd=REPO,
                          env=env, capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> pathlib.Path:
    out = tmp_path_factory.mktemp("docs") / "site"
    run = _build(out)
    assert run.returncode == 0, run.stdout + run.stderr
    return out


def _nav_files() -> list[str]:
    import yaml  # mkdocs depends on PyYAML

    class Loader(yaml.SafeLoader):  # mkdocs.yml may hold !!python/name tags; the nav does not need them
        pass

    Loader.add_multi_constructor("tag:yaml.org,2002:python/", lambda loader, suffix, node: None)
    nav = yaml.load((REPO / "mkdocs.yml").read_text(), Loader=Loader)["nav"]

    def walk(items):
        for item in items:
            for value in item.values() if isinstance(item, dict) else [item]:
                yield from walk(value) if isinstance(value, list) else [value]

    return list(walk(nav))


def test_the_pages_come_in_a_newcomers_order_then_the_api():
    files = _nav_files()
    api = [f for f in files if f.startswith("api/")]
    assert files[: len(PAGES)] == PAGES and files[len(PAGES):] == api
    for name in API:
        page = name.split(".")[0]
        assert f"api/{page}.md" in api, f"no API page for jaxgrasp.{page}"


def test_the_site_builds_strictly_and_renders_every_module(site):
    for page in PAGES:
        assert (site / page.replace(".md", ".html")).is_file(), page
    for name, member in API.items():
        text = (site / "api" / f"{name.split('.')[0]}.html").read_text()
        assert f'id="jaxgrasp.{name}"' in text, f"jaxgrasp.{name} not rendered"
        if member:
            assert f'id="jaxgrasp.{name}.{member}"' in text, f"jaxgrasp.{name}.{member} not rendered"
    # A guide's cross-reference into the API resolved to the object's anchor.
    assert 'href="api/detect.html#jaxgrasp.detect.GraspDetector"' in (site / "quickstart.html").read_text()
    # The README's sections are included, not copied: the install page holds the README's test command.
    readme_test = re.search(r"^python3 -m venv .* -m pytest .*$", (REPO / "README.md").read_text(), re.M).group(0)
    assert readme_test in _text(site / "install.html")
    benchmarks = (site / "benchmarks.html").read_text()  # benchmarks/README.md, included and rendered
    assert 'id="inferencepy"' in benchmarks and "--8&lt;--" not in benchmarks


class _Resources(html.parser.HTMLParser):
    """Every URL a page loads at view time (scripts, styles, icons, images, frames; not the links a reader
    follows)."""

    def __init__(self):
        super().__init__()
        self.urls = []

    def handle_starttag(self, tag, attrs):
        attrs = dict(attrs)
        if tag in ("script", "img", "iframe", "source", "video", "audio", "embed") and attrs.get("src"):
            self.urls.append(attrs["src"])
        if tag == "link" and attrs.get("href") and attrs.get("rel") != "canonical":
            self.urls.append(attrs["href"])
        if tag == "object" and attrs.get("data"):
            self.urls.append(attrs["data"])


def _text(page: pathlib.Path) -> str:
    return re.sub(r"<[^>]+>", "", page.read_text()).replace("&amp;", "&").replace("&#39;", "'").replace("&quot;", '"')


def test_the_site_loads_nothing_from_the_network(site):
    external = re.compile(r"^(https?:)?//", re.I)
    pages = sorted(site.rglob("*.html"))
    assert len(pages) > len(PAGES) + len(API) // 2
    for page in pages:
        parser = _Resources()
        parser.feed(page.read_text())
        assert parser.urls, page
        assert not [u for u in parser.urls if external.match(u)], page
    for asset in [*site.rglob("*.css"), *site.rglob("*.js")]:  # no web fonts or CDN imports in the theme
        text = asset.read_text(errors="replace")
        assert "fonts.googleapis" not in text and "fonts.gstatic" not in text, asset
        assert not re.search(r"@import\s+(url\()?[\"']?(https?:)?//", text), asset


# ------------------------------------------------------------------------------------------- in a browser
def _serve(root: pathlib.Path):
    import functools
    import http.server

    handler = functools.partial(http.server.SimpleHTTPRequestHandler, directory=str(root))
    handler.log_message = lambda *args: None
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    return server


@pytest.fixture(scope="module")
def browser():
    with chromium() as driver:  # Debian's headless Chromium, network fetches made console errors
        yield driver


@pytest.fixture(scope="module")
def served(site):
    server = _serve(site)
    yield f"http://127.0.0.1:{server.server_address[1]}"
    server.shutdown()
    server.server_close()


def _open(driver, url: str):
    from selenium.webdriver.support.ui import WebDriverWait

    driver.get_log("browser")  # drop what the previous page said
    driver.get(url)
    WebDriverWait(driver, 30).until(lambda d: d.execute_script("return document.readyState") == "complete")
    # Every image is decoded (a broken path gives naturalWidth 0) and the theme's script ran.
    WebDriverWait(driver, 30).until(lambda d: d.execute_script(
        "return [...document.images].every(i => i.complete && i.naturalWidth > 0)"))
    assert driver.execute_script("return typeof document$ !== 'undefined'"), "Material's bundle did not run"


@pytest.mark.parametrize("page, heading, figure", [
    ("index.html", "jaxgrasp", "docs-home.png"),
    ("quickstart.html", "Quickstart", "docs-quickstart.png"),
    ("api/detect.html", "jaxgrasp.detect", "docs-api-detect.png"),
])
def test_a_reader_opens_the_page_without_console_errors(browser, served, page, heading, figure):
    from selenium.webdriver.common.by import By

    _open(browser, f"{served}/{page}")
    assert browser.find_element(By.CSS_SELECTOR, "article h1").text.strip() == heading
    nav = [a.text.strip() for a in browser.find_elements(By.CSS_SELECTOR, "nav.md-nav--primary a.md-nav__link")]
    assert "Quickstart" in nav and "Your own objects" in nav
    if page == "quickstart.html":
        figure_img = browser.find_element(By.CSS_SELECTOR, "article img[src$='pcd0100r-rgb-grasps.png']")
        assert figure_img.get_property("naturalWidth") > 100
    if page.startswith("api/"):
        assert browser.find_elements(By.ID, "jaxgrasp.detect.GraspDetector")
        assert "from_export" in browser.find_element(By.CSS_SELECTOR, "article").text
    browser.save_screenshot(str(FIGURES / figure))
    assert not console_errors(browser), console_errors(browser)


def test_search_answers_offline(browser, served):
    """Material's search runs in a web worker on search/search_index.json, from the same server: no network."""
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import WebDriverWait

    _open(browser, f"{served}/index.html")
    box = browser.find_element(By.CSS_SELECTOR, "input.md-search__input")  # in the header at this width
    box.click()
    box.send_keys("hand-eye")
    # The list is re-rendered as the worker answers: read it in one script call, not element by element.
    read = "return [...document.querySelectorAll('.md-search-result__item')].map(e => e.textContent)"
    WebDriverWait(browser, 30).until(lambda d: any("hand-eye" in r.lower() for r in d.execute_script(read)))
    results = browser.execute_script(read)
    assert any("Hand-eye calibration" in r for r in results), results  # the robot page's section
    browser.save_screenshot(str(FIGURES / "docs-search.png"))
    assert not console_errors(browser), console_errors(browser)


# ------------------------------------------------------------------------------------------ the quickstart
# The quickstart's commands as the page gives them, plus these flags: the page's train.pretrain is the full
# 10-minute recipe; here it is the size of the suite's other tiny runs (test_training's network, 64 px, a
# few batches, 16 scenes in a private cache), which exercises every flag and file the page's commands use.
SMALL = {"train.pretrain": ["--network", "squeezenet", "--head", "regression", "--crop-size", "200",
                            "--input-size", "64", "--batch-size", "4", "--epochs", "1", "--batches-per-epoch", "2",
                            "--val-batches", "1", "--lr-schedule", "constant", "--seed", "1",
                            "--synthetic-count", "16", "--cache-dir", "{tmp}/cache", "--no-progress"]}


def _blocks(kind: str) -> list[str]:
    text = (DOCS / "quickstart.md").read_text().split("## Every command")[0]
    return re.findall(rf"^```{kind}\n(.*?)^```", text, re.M | re.S)


def _commands() -> list[list[str]]:
    lines = [line for block in _blocks("bash") for line in block.splitlines() if line.strip()]
    return [shlex.split(line.split(" #")[0]) for line in lines]


def _env() -> dict:
    return {**os.environ, "JAX_PLATFORMS": "cpu",
            "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}


def _run(argv: list[str], cwd: pathlib.Path, shared: pathlib.Path) -> subprocess.CompletedProcess:
    assert argv[:2] == ["python", "-m"], argv
    module = argv[2]
    args = [a.replace("../shared/", f"{shared}/") for a in argv[3:]]
    args += [a.replace("{tmp}", str(cwd)) for a in SMALL.get(module, [])]
    run = subprocess.run([sys.executable, "-m", module, *args], cwd=cwd, env=_env(), capture_output=True, text=True,
                         timeout=600)
    assert run.returncode == 0, f"{' '.join(argv)}\n{run.stdout}\n{run.stderr}"
    return run


def test_the_quickstart_runs_as_written(tmp_path, real_data):
    shared = real_data.parent.parent
    commands = _commands()
    assert [c[2] for c in commands] == ["train.predict", "train.pretrain", "train.evaluate", "train.export",
                                        "train.predict"]
    # 1. The shipped model on the real frame gives the grasp the page shows (to float tolerance).
    run = _run(commands[0], tmp_path, shared)
    shown = re.search(r"1: centre \(([\d.]+), ([\d.]+)\) px, angle ([-\d.]+) deg, opening ([\d.]+) px, "
                      r"quality ([\d.]+)", (DOCS / "quickstart.md").read_text())
    got = re.search(r"1: centre \(([\d.]+), ([\d.]+)\) px, angle ([-\d.]+) deg, opening ([\d.]+) px, "
                    r"quality ([\d.]+)", run.stdout)
    assert got, run.stdout
    got, shown = [float(v) for v in got.groups()], [float(v) for v in shown.groups()]
    assert got[:4] == pytest.approx(shown[:4], abs=1.0)  # centre, angle, opening: to a pixel, a degree
    assert got[4] == pytest.approx(shown[4], abs=0.1)  # quality: the page's figure, give or take calibration
    assert (tmp_path / "grasps" / "pcd0100r.grasps.json").is_file()
    assert (tmp_path / "grasps" / "pcd0100r.grasps.png").is_file()
    # The Python version of it, with the page's path to the frame.
    (code,) = _blocks("python")
    py = subprocess.run([sys.executable, "-c", code.replace("../shared/", f"{shared}/")], cwd=tmp_path, env=_env(),
                        capture_output=True, text=True, timeout=300)
    assert py.returncode == 0, py.stderr
    lines = py.stdout.strip().splitlines()
    first = re.match(r"\((\d+), (\d+)\) px, angle ([-+][\d.]+), opening (\d+) px, quality ([\d.]+)", lines[0])
    assert first, py.stdout
    x, y, angle, width, quality = (float(v) for v in first.groups())
    # The command's grasp: the same detector on the same frame.
    assert [x, y, np.degrees(angle), width] == pytest.approx(got[:4], abs=1.0)
    assert quality == pytest.approx(got[4], abs=0.01)
    assert lines[-1] == "['angle_logits', 'quality', 'width']"  # the class head's maps
    # 2. Train, score, export, run the export without JAX: each writes what the next one reads.
    _run(commands[1], tmp_path, shared)
    assert (tmp_path / "checkpoints" / "cornell.ckpt").is_dir()
    assert (tmp_path / "checkpoints" / "cornell.logs" / "curves.png").is_file()
    evaluated = _run(commands[2], tmp_path, shared)
    assert re.search(r"top-1 accuracy [\d.]+", evaluated.stdout), evaluated.stdout
    _run(commands[3], tmp_path, shared)
    assert (tmp_path / "checkpoints" / "cornell.onnx").is_file()
    _run(commands[4], tmp_path, shared)
    assert list((tmp_path / "grasps-synthetic").glob("*.grasps.json"))


def test_the_transfer_pages_surgery_prints_what_the_page_shows(tmp_path):
    """The parameter-tree example of docs/transfer.md, run as written; its output is the page's text block."""
    page = (DOCS / "transfer.md").read_text()
    (code,) = re.findall(r"^```python\n(.*?)^```", page, re.M | re.S)
    (shown,) = re.findall(r"^```text\n(.*?)^```", page, re.M | re.S)
    run = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=_env(), capture_output=True, text=True,
                         timeout=300)
    assert run.returncode == 0, run.stderr
    assert run.stdout.strip().splitlines() == shown.strip().splitlines()


# ------------------------------------------------------------------------------------------------ the README
def test_the_readme_is_a_front_door_into_the_site():
    readme = (REPO / "README.md").read_text()
    lines = readme.splitlines()
    assert 80 <= len(lines) <= 150, len(lines)
    assert "docs/own-objects.md" in "\n".join(lines[:20])  # on the first screen
    assert "docs/figures/pcd0100r-rgb-grasps.png" in readme
    links = re.findall(r"\]\(([^)#]+)(?:#[^)]*)?\)", readme)
    local = [link for link in links if not re.match(r"^[a-z]+:", link)]
    assert len(local) >= 12
    for link in local:
        assert (REPO / link).exists(), f"README links to {link}, which does not exist"
    for page in PAGES[1:]:
        if page not in ("results.md", "real-crops.md", "design-notes.md"):
            assert f"(docs/{page})" in readme, f"the README does not link to docs/{page}"
    # The sections went to the site: no second copy of them here.
    for moved in ("## Reliability", "## Coming from GG-CNN", "## Layout", "### ROS 2", "## Data"):
        assert moved not in readme

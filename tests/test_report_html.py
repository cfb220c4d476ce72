"""`tarp report --html DIR`: one self-contained page with every figure and table of a real store (transfer
runs, probe runs and saliency maps), read back from the HTML, and opened in headless Chromium to check
that its images render (skipped only where no Chromium is installed)."""

import base64
import io
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from datetime import datetime, timezone
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from test_report_aggregate import fill_store
from tarp_core.errors import BadInput
from tarp_core.report.html import write_html_report
from tarp_core.report.style import KNOWN_COLOURS
from tarp_core.store import Store

REPO = Path(__file__).resolve().parents[1]
NOW = datetime(2024, 5, 6, 7, 8, tzinfo=timezone.utc)
CHROMIUM = next((p for p in (shutil.which("chromium"), shutil.which("chromium-browser"), "/usr/bin/chromium")
                 if p and os.path.exists(p)), None)


def add_analysis_runs(url, folder: Path):
    """Probe runs (state MSE, background accuracy) and saliency runs of two methods on the same frames."""
    store = Store(url)
    for method, seed, target, metrics in (
            ("tarp-bc", 0, "state", {"probe/state_mse": 0.3}), ("tarp-bc", 1, "state", {"probe/state_mse": 0.4}),
            ("atc", 0, "state", {"probe/state_mse": 0.8}),
            ("tarp-bc", 0, "background", {"probe/background_accuracy": 0.5, "probe/background_chance": 0.25})):
        with store.run(kind="probe", method=method, suite="dmc", seed=seed, config={"target": target}) as run:
            run.log(100, metrics)
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 255, size=(2, 16, 16, 3), dtype=np.uint8)
    for method in ("tarp-bc", "atc"):
        with store.run(kind="probe", method=method, suite="dmc", seed=0, config={"target": "saliency"}) as run:
            path = folder / f"saliency-{run.id}.npz"
            np.savez_compressed(path, frames=frames, maps=rng.random((2, 16, 16)))
            run.add_artifact("saliency-maps", path)
            run.log(0, {"saliency/mean_abs_grad": 0.1})
    # a recipe's runs: tarp-bc on walk and its state probes
    for run in store.list_runs(method="tarp-bc"):
        if run.task == "walk" or run.config.get("target") == "state":
            store.tag_run(run.id, {"recipe": "tiny-study"})
    store.close()


@pytest.fixture(scope="module")
def store_url(tmp_path_factory):
    folder = tmp_path_factory.mktemp("html")
    url = fill_store(f"sqlite:///{folder}/runs.db")
    add_analysis_runs(url, folder)
    return url


class PageParser(HTMLParser):
    """The page's images, headings, table cells and every attribute value."""

    def __init__(self):
        super().__init__()
        self.images, self.headings, self.cells, self.attrs, self.tags = [], [], [], [], set()
        self._in = None

    def handle_starttag(self, tag, attrs):
        self.tags.add(tag)
        attrs = dict(attrs)
        self.attrs += [v for v in attrs.values() if v]
        if tag == "img":
            self.images.append(attrs)
        self._in = tag if tag in ("h2", "td") else None

    def handle_endtag(self, tag):
        self._in = None

    def handle_data(self, data):
        if self._in == "h2":
            self.headings.append(data)
        elif self._in == "td":
            self.cells.append(data)


def _parse(path) -> PageParser:
    parser = PageParser()
    parser.feed(Path(path).read_text(encoding="utf-8"))
    return parser


def _decode(src) -> Image.Image:
    assert src.startswith("data:image/png;base64,")
    img = Image.open(io.BytesIO(base64.b64decode(src.split(",", 1)[1])))
    img.load()
    return img


@pytest.fixture(scope="module")
def page(store_url, tmp_path_factory):
    return write_html_report(Store(store_url), tmp_path_factory.mktemp("page") / "out", now=NOW)


def test_page_holds_every_figure_and_table_self_contained(page, store_url):
    assert page.name == "index.html" and sorted(p.name for p in page.parent.iterdir()) == ["index.html"]
    text = page.read_text(encoding="utf-8")
    assert "<title>tarp report</title>" in text and f"store: {store_url}" in text
    assert "written: 2024-05-06 07:08 UTC" in text
    parsed = _parse(page)
    assert parsed.headings == ["Transfer: dmc / run", "Transfer: dmc / walk", "Mean over tasks: dmc",
                               "Aggregates over seeds and tasks", "Frozen vs finetuned encoders",
                               "Probing the frozen representations", "Saliency"]
    sizes = [_decode(img["src"]).size for img in parsed.images]  # every image is an embedded PNG
    assert len(sizes) == 6 and sizes[0] == (960, 600)
    # nothing the page needs lies outside it
    assert not parsed.tags & {"link", "script", "iframe", "object"}
    assert not [a for a in parsed.attrs if re.match(r"\s*(https?:|//|file:)", a)]
    assert "url(" not in text and "@import" not in text
    cells = parsed.cells
    assert "90.0 [65.2, 114.8]" in cells  # tarp-bc on run, the transfer table: 90 +- t(2) * 10 / sqrt(3)
    assert "0.900 [0.825, 0.975]" in cells and "0.550 [0.475, 0.625]" in cells  # IQM, aggregate table
    assert "tarp-bc (finetuned)" in cells and "tarp-bc (sqil)" in cells
    assert "probe/state_mse" in cells and "0.350" in cells[cells.index("probe/state_mse") + 2]  # (0.3 + 0.4) / 2
    assert "0.250" in cells  # the background probe's chance level


def test_figures_are_in_the_paper_palette(page):
    images = [_decode(img["src"]).convert("RGB") for img in _parse(page).images]
    sapphire = np.array([int(KNOWN_COLOURS["tarp-bc"][i:i + 2], 16) for i in (1, 3, 5)])
    for img in images[:5]:  # transfer, mean over tasks, finetune: tarp-bc in every one
        pixels = np.asarray(img, dtype=np.float64)
        assert (np.abs(pixels - sapphire).max(axis=2) < 12).sum() > 100


def test_filters_and_nothing_to_report(store_url, tmp_path):
    page = write_html_report(Store(store_url), tmp_path / "walk", task="walk", now=NOW)
    headings = _parse(page).headings
    assert headings[0] == "Transfer: dmc / walk" and "Frozen vs finetuned encoders" not in headings
    empty = f"sqlite:///{tmp_path}/empty.db"
    Store(empty).close()
    with pytest.raises(BadInput, match="nothing to report"):
        write_html_report(Store(empty), tmp_path / "none")
    (tmp_path / "file").write_text("x")
    with pytest.raises(BadInput, match="is a file"):
        write_html_report(Store(store_url), tmp_path / "file")


def test_a_recipes_runs_only(store_url, tmp_path):
    page = write_html_report(Store(store_url), tmp_path / "recipe", recipe="tiny-study", now=NOW)
    parsed = _parse(page)
    assert "<title>tarp report: recipe tiny-study</title>" in page.read_text(encoding="utf-8")
    assert parsed.headings == ["Transfer: dmc / walk", "Aggregates over seeds and tasks",
                               "Probing the frozen representations"]
    assert "atc" not in parsed.cells and "background" not in parsed.cells
    with pytest.raises(BadInput, match="no runs are tagged recipe=nope"):
        write_html_report(Store(store_url), tmp_path / "nope", recipe="nope")


def test_cli_html(store_url, tmp_path):
    env = {**os.environ, "MUJOCO_GL": "egl", "PYTHONPATH": str(REPO)}
    done = subprocess.run([sys.executable, "-m", "tarp_cli", "--db", store_url, "report", "--html",
                           str(tmp_path / "site"), "--json"], cwd=tmp_path, env=env, capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    path = Path(json.loads(done.stdout)["html"])
    assert path == tmp_path / "site" / "index.html" and len(_parse(path).images) == 6


# ---- the browser check ---------------------------------------------------------------------------

def _chromium(url: str, *args) -> subprocess.CompletedProcess:
    with tempfile.TemporaryDirectory() as profile:
        return subprocess.run(
            [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
             "--disable-background-networking", "--disable-component-update", "--disable-sync",
             f"--user-data-dir={profile}", *args, url], capture_output=True, text=True, timeout=90)


def _screenshot(html_path: Path, png: Path) -> np.ndarray:
    done = _chromium(html_path.as_uri(), f"--screenshot={png}", "--window-size=1200,2000",
                     "--hide-scrollbars")
    assert png.exists(), done.stderr[-2000:]
    img = Image.open(png)
    img.verify()
    img = Image.open(png).convert("RGB")
    assert img.size == (1200, 2000)
    return np.asarray(img, dtype=np.int64)


def _near(pixels, hex_colour, tol=12) -> int:
    colour = np.array([int(hex_colour[i:i + 2], 16) for i in (1, 3, 5)])
    return int((np.abs(pixels - colour).max(axis=2) < tol).sum())


@pytest.mark.skipif(CHROMIUM is None, reason="no Chromium (make install puts it in place where it can)")
def test_chromium_renders_the_report_images(page, tmp_path):
    # the images decode: a script in a copy of the page reads their decoded sizes after load
    text = page.read_text(encoding="utf-8")
    sizes = [_decode(img["src"]).size for img in _parse(page).images]
    probe = tmp_path / "probe.html"
    probe.write_text(text.replace("</body>", """<script>
window.addEventListener("load", function () {
  document.body.setAttribute("data-decoded", Array.from(document.images).map(function (i) {
    return i.complete && i.naturalWidth ? i.naturalWidth + "x" + i.naturalHeight : "broken"; }).join(" "));
});</script></body>"""), encoding="utf-8")
    dom = _chromium(probe.as_uri(), "--virtual-time-budget=5000", "--dump-dom")
    decoded = re.search(r'data-decoded="([^"]*)"', dom.stdout)
    assert decoded, dom.stderr[-2000:]
    assert decoded.group(1).split() == [f"{w}x{h}" for w, h in sizes]

    # the screenshot is a real, busy image whose plot colours come from the images: without them
    # (same page, images emptied) the method colours are gone
    shot = _screenshot(page, tmp_path / "page.png")
    assert len(np.unique(shot.reshape(-1, 3), axis=0)) > 500
    assert (shot < 250).any(axis=2).mean() > 0.05  # not a blank white page
    bare = tmp_path / "bare.html"
    bare.write_text(re.sub(r'src="data:image/png;base64,[^"]*"', 'src=""', text), encoding="utf-8")
    without = _screenshot(bare, tmp_path / "bare.png")
    for method in ("tarp-bc", "atc"):
        assert _near(shot, KNOWN_COLOURS[method]) > 300, method
        assert _near(without, KNOWN_COLOURS[method]) == 0, method


def test_cli_probe_and_saliency_plots(store_url, tmp_path):
    env = {**os.environ, "MUJOCO_GL": "egl", "PYTHONPATH": str(REPO)}

    def tarp(*args):
        return subprocess.run([sys.executable, "-m", "tarp_cli", "--db", store_url, "report", *args], cwd=tmp_path,
                              env=env, capture_output=True, text=True, timeout=120)

    probe = tarp("--plot", "probe", "--json")
    assert probe.returncode == 0, probe.stderr
    doc = json.loads(probe.stdout)
    assert doc["plots"] == ["reports/probe.png"] and Image.open(tmp_path / "reports" / "probe.png").size[0] > 100
    state = {r["method"]: r for r in doc["rows"] if r["target"] == "state"}
    assert state["tarp-bc"]["mean"] == pytest.approx(0.35) and state["atc"]["lo"] is None
    table = tarp("--plot", "probe", "--format", "markdown", "--out", str(tmp_path / "figs"))
    assert table.returncode == 0 and "| dmc | tarp-bc | background | probe/background_accuracy | 1 | 0.500 | 0.250 |" \
        in table.stdout, table.stderr
    assert (tmp_path / "figs" / "probe.png").exists()
    saliency = tarp("--plot", "saliency", "--out", str(tmp_path / "sal.png"))
    assert saliency.returncode == 0 and saliency.stdout.strip() == f"wrote {tmp_path / 'sal.png'}", saliency.stderr
    _decode("data:image/png;base64," + base64.b64encode((tmp_path / "sal.png").read_bytes()).decode())
    bad = tarp("--plot", "saliency", "--runs", "1")  # run 1 is a transfer run
    assert bad.returncode == 2 and "not a saliency run" in bad.stderr
    recipe = tarp("--plot", "saliency", "--recipe", "tiny-study")
    assert recipe.returncode == 2 and "recipe tiny-study has no saliency runs" in recipe.stderr
    rows = tarp("--recipe", "tiny-study", "--table", "aggregate", "--json")
    assert rows.returncode == 0, rows.stderr
    assert [(r["method"], r["tasks"], r["runs"]) for r in json.loads(rows.stdout)["rows"]] == [("tarp-bc", 1, 3)]

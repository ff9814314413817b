"""What a researcher reads: the scorecard across cases, the report as one web page, the
particles as VTK files for ParaView."""
import base64
import shutil
import xml.etree.ElementTree as ET
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from shiftbench import scorecard
from shiftbench.api import Metric, Reading

from command import shiftbench



def test_scorecard_ranks_by_magnitude_with_ties():
    """A signed error ranks by its magnitude; values equal to three significant digits (or
    within the spread over repetitions) share a rank; a run without the value is unranked."""
    acc = pd.DataFrame({
        "dx": [0.1] * 6, "status": ["completed"] * 5 + ["diverged"],
        "label": ["a", "b", "c", "c", "d", "e"],
        "err": [0.050, -0.010, 0.0301, 0.0299, 0.03004, np.nan],
        "relative_cpu": [1.0, 1.2, 1.5, 1.7, 2.0, np.nan]})
    metric = Metric("err", "-", relative=True)
    rows = {r["label"]: r for r in scorecard.headline_rows("case", (Reading("err"),),
                                                         lambda name: metric, acc)}
    assert rows["b"]["rank"] == 1  # -1 % is the smallest error
    assert rows["c"]["value"] == pytest.approx(0.03) and rows["c"]["spread"] == pytest.approx(2e-4)
    assert rows["c"]["rank"] == rows["d"]["rank"] == 2  # within c's spread over repetitions
    assert rows["a"]["rank"] == 4 and np.isnan(rows["e"]["rank"]) and rows["a"]["ranked"] == 4
    assert rows["c"]["relative_cpu"] == pytest.approx(1.6)
    text = scorecard.markdown(pd.DataFrame(list(rows.values())))
    assert "* `b`: best in case (err); last in none\n" in text
    assert "* `e`: best in none; last in none; did not complete in case (diverged)" in text


def test_a_completed_run_with_a_non_finite_headline_ranks_last():
    """inf would rank first where higher is better and NaN would drop out: both rank last,
    said in the cell; a run that did not complete stays unranked."""
    acc = pd.DataFrame({"dx": [0.1] * 4, "status": ["completed"] * 3 + ["diverged"],
                        "label": ["a", "b", "c", "d"], "t_reached": [1.0, 1.0, 1.0, 0.5],
                        "gain": [0.5, np.inf, 0.7, np.nan], "relative_cpu": [1.0] * 4})
    metric = Metric("gain", "-", lower_is_better=False)
    rows = {r["label"]: r for r in scorecard.headline_rows("case", (Reading("gain"),),
                                                         lambda name: metric, acc)}
    assert [rows[k]["rank"] for k in "acb"] == [2, 1, 3] and rows["b"]["ranked"] == 3
    assert np.isnan(rows["d"]["rank"])
    text = scorecard.markdown(pd.DataFrame(list(rows.values())))
    assert "non-finite (NaN or inf in a completed run: ranked last) (#3/3" in text
    assert "* `b`: best in none; last in case (gain)" in text


class _Page(HTMLParser):
    def __init__(self):
        super().__init__()
        self.images, self.links, self.tables = [], [], []

    def handle_starttag(self, tag, attrs):
        attrs = dict(attrs)
        if tag == "img":
            self.images.append(attrs.get("src", ""))
        elif tag == "a":
            self.links.append(attrs.get("href", ""))
        elif tag == "table":
            self.tables.append({"th": 0, "td": 0})
        elif tag in ("th", "td") and self.tables:
            self.tables[-1][tag] += 1


@pytest.fixture(scope="module")
def two_cases(tmp_path_factory):
    """Two cases (one open, one walled) with two methods each in one results folder, and its
    report."""
    out = tmp_path_factory.mktemp("two")
    for args in (("elliptical_drop", "--dx", "0.05", "--t-end", "0.002"),
                 ("hydrostatic_tank", "--dx", "0.1", "--t-end", "0.1")):
        run = shiftbench("run", *args, "--shifter", "no_shifting", "--shifter", "delta_plus",
                         "--threads", "1", "--output", str(out), "--quiet")
        assert run.returncode == 0, run.stderr
    rep = shiftbench("report", str(out))
    assert rep.returncode == 0, rep.stderr
    return out


def test_scorecard_of_two_cases(two_cases):
    card = pd.read_csv(two_cases / "report" / "scorecard.csv")
    assert set(card["case"]) == {"elliptical_drop", "hydrostatic_tank"}
    assert set(card["headline"]) == {"axis_error_minor", "max_speed_ratio"}
    for _, g in card.groupby(["case", "headline", "dx"]):
        assert sorted(g["rank"]) in ([1, 2], [1, 1]) and set(g["ranked"]) == {2}
    text = (two_cases / "report" / "scorecard.md").read_text()
    assert "elliptical_drop: axis_error_minor (dx 0.05; smaller magnitude better)" in text and "`delta_plus`: best in" in text
    assert "[Scorecard](scorecard.md)" in (two_cases / "report" / "index.md").read_text()


def test_the_report_is_one_page_that_opens_offline(two_cases):
    """index.html: every figure embedded as a PNG that decodes, one per figure file of the
    report, every table with a header and rows, every link to a file that exists."""
    report = two_cases / "report"
    page = _Page()
    page.feed((report / "index.html").read_text())
    pngs = sorted(report.rglob("*.png"))
    assert len(page.images) == len(pngs) > 0
    for src in page.images:
        assert src.startswith("data:image/png;base64,"), src[:60]
        assert base64.b64decode(src.split(",", 1)[1])[:8] == b"\x89PNG\r\n\x1a\n"
    assert len(page.tables) >= 5 and all(t["th"] and t["td"] for t in page.tables), page.tables
    files = [link for link in page.links if link and not link.startswith(("#", "http"))]
    assert files and all((report / link).exists() for link in files), files


def test_the_report_in_a_real_browser(two_cases):
    """Where Playwright and a Chromium are installed: the page (under 5 MB) loads offline in
    under 2 s, each of its (lazily loaded) images decodes (natural width > 0) and the
    scorecard table is there."""
    sync_api = pytest.importorskip("playwright.sync_api", reason="Playwright is not installed "
                                   "(pip install playwright; a Chromium: apt-get install chromium)")
    import shutil
    system = shutil.which("chromium") or shutil.which("chromium-browser")
    with sync_api.sync_playwright() as p:
        try:
            # the flags: this machine's network is closed, and Chromium's background calls
            # would otherwise be refused at every start
            flags = ["--no-sandbox", "--disable-gpu", "--disable-background-networking",
                     "--disable-component-update", "--no-first-run"]
            browser = (p.chromium.launch(executable_path=system, args=flags) if system
                       else p.chromium.launch(args=flags))
        except Exception as exc:  # no browser binary on this machine
            pytest.skip(f"no Chromium for Playwright here: {str(exc).splitlines()[0]}")
        index = two_cases / "report" / "index.html"
        assert index.stat().st_size < 5_000_000
        page = browser.new_page()
        page.goto(index.as_uri(), wait_until="load")
        loaded = page.evaluate("performance.getEntriesByType('navigation')[0].loadEventEnd")
        assert 0 < loaded < 2000, f"the page took {loaded:.0f} ms to load"
        # the figures load lazily (as a reader scrolls to them): ask for each, then look
        widths = page.evaluate("""async () => {
            const images = [...document.images];
            images.forEach(e => { e.loading = "eager"; });
            await Promise.all(images.map(e => e.decode().catch(() => null)));
            return images.map(e => e.naturalWidth); }""")
        assert widths and min(widths) > 0
        assert page.locator("#scorecard").count() == 1
        browser.close()


def test_snapshots_as_vtk_files(two_cases):
    """`shiftbench export DIR --vtk`: one VTU per run and instant with the particles' fields,
    read back by meshio with the run's particle count, walls apart, a .pvd per run."""
    import meshio
    out = shiftbench("export", str(two_cases), "--vtk")
    assert out.returncode == 0 and "4 VTK time series" in out.stdout, out.stdout + out.stderr
    from shiftbench.export import series_names
    sm = pd.read_parquet(two_cases / "summary.parquet")
    stems = series_names(sm)
    for _, run in sm.iterrows():
        stem = stems[run["run_id"]]  # named as a reader names the run, never by a hash
        assert stem == f"{run['case']}.{run['label']}.dx{run['dx']:g}.r{run['repeat']}"
        pvd = ET.parse(two_cases / "vtk" / f"{stem}.pvd").getroot()
        sets = pvd.findall("./Collection/DataSet")
        fluid = [s for s in sets if s.get("part") == "0"]
        assert [float(s.get("timestep")) for s in fluid] == [pytest.approx(run["t_end"])]
        mesh = meshio.read(two_cases / "vtk" / fluid[0].get("file"))
        assert mesh.points.shape == (run["n_particles"], 3)
        assert {"velocity", "p", "free_surface"} <= set(mesh.point_data)
        if run["shifter"] == "delta_plus":
            assert "shift" in mesh.point_data and np.abs(mesh.point_data["shift"]).max() > 0
        walled = [s for s in sets if s.get("part") == "1"]
        assert bool(walled) == (run["case"] == "hydrostatic_tank")
    bad = shiftbench("export", str(Path(two_cases) / "nope"), "--vtk")
    assert bad.returncode == 2 and "holds no particle snapshots" in bad.stderr


def test_a_report_of_several_folders(two_cases, tmp_path):
    """`shiftbench report A B --output R` reads the folders as one (a run found twice is
    taken once, with a note); without --output it is a one-line error."""
    bad = shiftbench("report", str(two_cases), str(two_cases))
    assert bad.returncode == 2 and "needs --output" in bad.stderr
    both = shiftbench("report", str(two_cases), str(two_cases), "--output", str(tmp_path / "r"))
    assert both.returncode == 0, both.stderr
    assert "4 run(s) of" in both.stderr and "taken from there" in both.stderr
    one = pd.read_csv(two_cases / "report" / "scorecard.csv")
    pd.testing.assert_frame_equal(pd.read_csv(tmp_path / "r" / "scorecard.csv"), one)


def test_a_linked_page_points_at_the_figure_files(two_cases, tmp_path):
    """--html link: the same page with every image a relative path to an existing PNG."""
    out = shiftbench("report", str(two_cases), "--output", str(tmp_path / "r"), "--html", "link")
    assert out.returncode == 0, out.stderr
    page = _Page()
    page.feed((tmp_path / "r" / "index.html").read_text())
    assert page.images and all(src.endswith(".png") and (tmp_path / "r" / src).is_file()
                               for src in page.images), page.images


def test_a_page_embeds_its_figures_only_while_they_stay_small(two_cases, tmp_path, monkeypatch):
    """--html auto (the default): the figures inside index.html up to EMBED_LIMIT bytes in
    all, linked (and loaded lazily) beyond it, so that a large report's page stays small."""
    from shiftbench import html_report
    folder = tmp_path / "r"
    shutil.copytree(two_cases / "report", folder)
    pngs = sorted(folder.rglob("*.png"))
    total = sum(p.stat().st_size for p in pngs)
    where = sorted({p.parent for p in pngs})
    sections = [(w.name, "text", w, sorted(p.stem for p in w.glob("*.png"))) for w in where]
    assert pngs
    for limit, embedded in ((total, True), (total - 1, False)):
        monkeypatch.setattr(html_report, "EMBED_LIMIT", limit)
        page = _Page()
        page.feed(html_report.write(folder, "t", sections, embed=None).read_text())
        assert len(page.images) == len(pngs)
        assert all(src.startswith("data:image/png;base64,") == embedded for src in page.images)
    assert 'loading="lazy"' in (folder / "index.html").read_text()


def test_axis_labels_are_wrapped_never_cut():
    """A metric's axis label keeps its whole first clause (brackets inside it too), drops
    only a closing remark in brackets, and wraps instead of cutting."""
    from shiftbench.api import Metric
    from shiftbench.report import _axis_label
    area = Metric("area_error", "-", "a_sph b_sph / (a b)_exact - 1 (inflation of the body)",
                  relative=True)
    assert _axis_label(area) == "a_sph b_sph / (a b)_exact - 1 [%]"
    long = Metric("linf", "-", "max h|grad C| over the non-free-surface particles; the NIIPS set")
    label = _axis_label(long)
    assert label.replace("\n", " ") == "max h|grad C| over the non-free-surface particles"
    assert all(len(line) <= 40 for line in label.splitlines()) and "…" not in label


def test_a_busy_cpu_time_is_marked_in_the_scorecard_cell():
    """A method whose CPU time was taken on a busy machine carries the mark in its scorecard
    cell, with the footnote; a card with no busy run has neither."""
    from shiftbench.api import Metric, Reading
    acc = pd.DataFrame([
        {"label": "a", "dx": 0.1, "status": "completed", "e": 0.1, scorecard.RELATIVE_CPU: 1.0,
         "machine_busy": False},
        {"label": "b", "dx": 0.1, "status": "completed", "e": 0.2, scorecard.RELATIVE_CPU: 1.3,
         "machine_busy": True}])
    rows = scorecard.headline_rows("case", [Reading("e")], lambda m: Metric(m, "-", "e"), acc)
    card = pd.DataFrame(rows)
    assert dict(zip(card["label"], card["busy"])) == {"a": False, "b": True}
    text = scorecard.markdown(card)
    assert "CPU ×1.30 †" in text and "CPU ×1.00 †" not in text
    assert "† CPU time measured while the machine was busy" in text
    calm = scorecard.markdown(card.assign(busy=False))
    assert "†" not in calm
    # the header says which way is better; the legend what the metric is
    assert "case: e (dx 0.1; smaller magnitude better)" in text and "* case: `e`: e; smaller" in text

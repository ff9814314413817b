"""What a report trusts: text from a plugin or from a received results folder shows as the
text it is (never live HTML, a script link or an image from outside the folder), names
from a table never become paths out of their folder, and links planted in the folders a
report or an export writes are never written through (docs/usage.md, "What a report
trusts")."""
import shutil
import textwrap
from html.parser import HTMLParser

import pandas as pd
import pytest

from shiftbench import markup

from command import shiftbench

HOSTILE = "<script>alert(1)</script><img src=x onerror=alert(2)>[go](javascript:alert(3))"

#: a case whose every declared text is hostile (the patch at rest of test_cases.py)
HOSTILE_CASE = textwrap.dedent('''
    import numpy as np
    from shiftbench import Case, Parameter, ParticleState, hookimpl
    from shiftbench.api import Metric, Reading, Reference

    BAD = %r

    class HostilePatch(Case):
        name = "hostile_patch"
        description = "a patch at rest " + BAD
        parameters = {
            "dx": Parameter(0.1, "m", "spacing", low=0.0, low_open=True),
            "t_end": Parameter(0.02, "s", "end time", low=0.0, low_open=True),
            "c0": Parameter(10.0, "m/s", "speed of sound", low=0.0, low_open=True),
            "rho0": Parameter(1000.0, "kg/m^3", "density", low=0.0, low_open=True),
            "U": Parameter(1.0, "m/s", "reference velocity", low=0.0, low_open=True),
        }
        metrics = (Metric("max_speed", "m/s <iframe src=x>", doc=BAD
                          + " ![x](../../outside/secret.png)", exact="`` ` <b>x</b>"),)
        readings = (Reading("max_speed"),)
        headlines = (Reading("max_speed"),)
        references = (Reference("paper <iframe src=y>", "source " + BAD,
                                {"max_speed": 0.0}),)

        def build(self, eos):
            s = (np.arange(12) + 0.5) * self.dx
            x, y = np.meshgrid(s, s)
            data = np.zeros((5, x.size))
            data[0], data[1], data[4] = x.ravel(), y.ravel(), self.rho0
            return ParticleState(data, np.full(x.size, self.rho0 * self.dx ** 2))

        def measure(self, state, t, ctx):
            return {"max_speed": float(np.hypot(state.data[2], state.data[3]).max())}

    @hookimpl
    def shiftbench_register_cases():
        return [HostilePatch]
''') % HOSTILE



class _Tags(HTMLParser):
    """Every start tag of a page with its attributes, and the page's text."""

    def __init__(self):
        super().__init__()
        self.tags, self.text = [], []

    def handle_starttag(self, tag, attrs):
        self.tags.append((tag, dict(attrs)))

    def handle_data(self, data):
        self.text.append(data)


def live_html(page: str) -> list:
    """What in ``page`` would run or load something it should not."""
    tags = _Tags()
    tags.feed(page)
    bad = [t for t, _ in tags.tags if t in ("script", "iframe", "object", "embed")]
    for tag, attrs in tags.tags:
        bad += [(tag, k) for k in attrs if k.startswith("on")]
        bad += [(tag, v) for k, v in attrs.items() if k in ("href", "src") and v
                and not v.startswith(("data:image/png;base64,", "#", "http:", "https:"))
                and ("javascript" in v.lower() or ".." in v)]
    return bad


@pytest.fixture(scope="module")
def hostile(tmp_path_factory):
    root = tmp_path_factory.mktemp("hostile")
    (root / "plugins").mkdir()
    (root / "plugins" / "hostile_case.py").write_text(HOSTILE_CASE)
    (root / "outside").mkdir()
    shutil.copy(markup.__file__, root / "outside" / "secret.png")  # any file will do
    out = root / "a" / "b"
    run = shiftbench("run", "hostile_patch", "--shifter", "no_shifting", "--threads", "1",
                     "--quiet", "--output", str(out), "--plugins-dir", str(root / "plugins"))
    assert run.returncode == 0, run.stderr
    return root, out


def test_markup_keeps_text_as_text():
    assert markup.text("a|b <i>`c`</i> *d*") == r"a\|b &lt;i&gt;\`c\`&lt;/i&gt; \*d\*"
    assert markup.code("x``y") == "```x``y```" and markup.code("`a") == "`` `a ``"
    assert markup.code("a|b") == r"a\|b"  # a pipe would split a table cell
    assert live_html(markup.clean_html(HOSTILE)) == []
    assert markup.inside(markup.Path("/tmp"), "../etc/passwd") is None


def test_a_plugins_declarations_reach_the_page_as_text(hostile):
    root, out = hostile
    rep = shiftbench("report", str(out), "--plugins-dir", str(root / "plugins"))
    assert rep.returncode == 0, rep.stderr
    page = (out / "report" / "index.html").read_text()
    # max_speed is declared without a group: a figure of its own all the same
    assert (out / "report" / "timeseries_max_speed.png").exists()
    assert live_html(page) == []
    assert "&lt;script&gt;" in page  # shown, not dropped: the reader sees what was declared
    tags = _Tags()
    tags.feed(page)
    images = [a.get("src", "") for t, a in tags.tags if t == "img"]
    assert images and all(src.startswith("data:image/png;base64,") for src in images)
    assert len(images) == len(list((out / "report").rglob("*.png")))  # the secret is not one
    for md in (out / "report").glob("*.md"):
        text = md.read_text()
        assert "<script" not in text and "<iframe" not in text, md.name


def test_a_received_tables_values_reach_the_page_as_text(hostile, tmp_path):
    root, out = hostile
    received = tmp_path / "received"
    shutil.copytree(out, received, ignore=shutil.ignore_patterns("report"))
    sm = pd.read_parquet(received / "summary.parquet")
    sm["cpu_model"] = HOSTILE
    sm["status"] = "completed" + HOSTILE
    sm.to_parquet(received / "summary.parquet", index=False)
    rep = shiftbench("report", str(received), "--plugins-dir", str(root / "plugins"))
    assert rep.returncode == 0, rep.stderr
    assert live_html((received / "report" / "index.html").read_text()) == []
    assert "<script" not in (received / "report" / "index.md").read_text()


@pytest.mark.parametrize("column", ["case", "run_id", "shifter"])
def test_a_table_name_that_is_a_path_is_refused(hostile, tmp_path, column):
    """A ``case`` of ``../../x`` once made ``report`` write 55 files outside its folder."""
    root, out = hostile
    received = tmp_path / "deep" / "er" / "received"
    shutil.copytree(out, received, ignore=shutil.ignore_patterns("report"))
    for name in ("summary.parquet", "timeseries.parquet"):
        table = pd.read_parquet(received / name)
        table[column] = "../../x"
        table.to_parquet(received / name, index=False)
    before = sorted(p for p in tmp_path.rglob("*") if "received" not in p.parts)
    rep = shiftbench("report", str(received))
    assert rep.returncode == 2 and "Traceback" not in rep.stderr
    assert f"column '{column}' holds '../../x', not a plain name" in rep.stderr, rep.stderr
    assert sorted(p for p in tmp_path.rglob("*") if "received" not in p.parts) == before


def test_links_planted_in_the_output_folders_are_not_written_through(hostile, tmp_path):
    root, out = hostile
    received = tmp_path / "received"
    shutil.copytree(out, received, ignore=shutil.ignore_patterns("report", "vtk"))
    victim = tmp_path / "victim.txt"
    victim.write_text("mine")
    from shiftbench.export import series_names
    run = next((out / "snapshots").glob("*.npz")).stem
    stem = series_names(pd.read_parquet(out / "summary.parquet"))[run]
    for folder, name in (("report", "index.md"), ("report", "accuracy.csv"),
                         ("vtk", stem + ".pvd")):
        (received / folder).mkdir(exist_ok=True)
        (received / folder / name).symlink_to(victim)
    assert shiftbench("report", str(received)).returncode == 0
    assert shiftbench("export", str(received), "--vtk").returncode == 0
    assert victim.read_text() == "mine"
    assert not (received / "report" / "index.md").is_symlink()
    shutil.rmtree(received / "vtk")
    (received / "vtk").symlink_to(tmp_path)  # the folder itself a link: refused
    bad = shiftbench("export", str(received), "--vtk")
    assert bad.returncode == 2 and "is a symbolic link" in bad.stderr, bad.stderr
    assert victim.read_text() == "mine"


@pytest.mark.parametrize("damage", ["garbage", "pickled"])
def test_a_damaged_snapshot_is_skipped_with_a_line(hostile, tmp_path, damage):
    """A snapshot file that is not the arrays shiftbench wrote: the report and the export
    skip it with a line naming it, never a traceback or a hint to unpickle it."""
    import numpy as np
    root, out = hostile
    received = tmp_path / "received"
    shutil.copytree(out, received, ignore=shutil.ignore_patterns("report", "vtk"))
    npz = next((received / "snapshots").glob("*.npz"))
    if damage == "garbage":
        npz.write_bytes(b"PK\x03\x04 not really a zip")
    else:
        np.savez(npz, **{"t0/x": np.array([object()], dtype=object)})
    for args in (["report", str(received)], ["export", str(received), "--vtk"]):
        done = shiftbench(*args)
        text = done.stdout + done.stderr
        assert "Traceback" not in text and "allow_pickle" not in text, text
        assert f"'{npz}' is damaged or not a shiftbench snapshot file" in text + (
            (received / "report" / "index.md").read_text() if args[0] == "report" else "")


def test_export_writes_the_attempt_the_summary_names(hostile, tmp_path):
    root, out = hostile
    received = tmp_path / "received"
    shutil.copytree(out, received, ignore=shutil.ignore_patterns("report", "vtk"))
    sm = pd.read_parquet(received / "summary.parquet")
    sm["attempt"] = "a-later-attempt"  # its snapshots are of the earlier one
    sm.to_parquet(received / "summary.parquet", index=False)
    done = shiftbench("export", str(received), "--vtk")
    assert "Traceback" not in done.stderr
    assert not list((received / "vtk").glob("*.vtu")) if (received / "vtk").exists() else True


@pytest.mark.parametrize("edit,message", [
    (lambda sm: sm.assign(dx="0.1"), "column 'dx' holds"),
    (lambda sm: sm.assign(cpu_s="fast"), "column 'cpu_s' holds"),
    (lambda sm: sm.drop(columns=["status"]), "has no column status"),
])
def test_a_received_table_with_text_or_missing_columns_is_one_line(hostile, tmp_path, edit,
                                                                   message):
    root, out = hostile
    received = tmp_path / "received"
    shutil.copytree(out, received, ignore=shutil.ignore_patterns("report", "vtk"))
    edit(pd.read_parquet(received / "summary.parquet")).to_parquet(
        received / "summary.parquet", index=False)
    rep = shiftbench("report", str(received))
    assert rep.returncode == 2 and message in rep.stderr, rep.stderr
    assert len(rep.stderr.strip().splitlines()) == 1


def test_a_nan_instant_in_a_snapshot_file_is_no_instant(hostile, tmp_path):
    import numpy as np
    from shiftbench import results
    root, out = hostile
    received = tmp_path / "received"
    shutil.copytree(out, received, ignore=shutil.ignore_patterns("report", "vtk"))
    npz = next((received / "snapshots").glob("*.npz"))
    with np.load(npz) as z:
        arrays = {k: z[k] for k in z.files}
    arrays.update({"tnan/x": np.zeros(3), "tnan/y": np.zeros(3), "tinf/x": np.zeros(3)})
    np.savez(npz, **arrays)
    times = results.snapshot_times(npz)
    assert times and all(np.isfinite(times))
    assert shiftbench("export", str(received), "--vtk").returncode == 0
    for pvd in (received / "vtk").glob("*.pvd"):
        assert "nan" not in pvd.read_text() and "inf" not in pvd.read_text()

"""numba's cache as shared state (docs/compiled-code.md): every hazard ends with the numbers
of a fresh-cache run, bit for bit, or a one-line error; never a signal, never other numbers.

Each test works on a cache folder of its own (NUMBA_CACHE_DIR): a copy of the test session's
warm cache where the hazard needs compiled entries to damage, an empty one where it needs a
cold compile (a killed compile, Ctrl-C while priming), so that only those compile from
nothing; they use the smallest runs that exercise the path (droplet dx 0.1). Those that
compile much (from nothing, or the neighbour search again) are marked cold_cache: the quick
subset leaves them out, and README.md's test command spreads them over both workers one by one
(``--dist loadgroup``, tests/conftest.py).
"""
import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

#: the solver, explicit and implicit shifting, as small as a run gets
RUN = ["-m", "shiftbench", "run", "oscillating_droplet", "--dx", "0.1", "--t-end", "0.3",
       "--shifter", "no_shifting", "--shifter", "delta_plus", "--shifter", "lniips",
       "--threads", "1", "--quiet"]

SEARCH = textwrap.dedent("""
    import json, sys
    import numpy as np
    from shiftbench import compiled
    from shiftbench.neighbors import build_csr
    rng = np.random.default_rng(11)
    x, y = rng.random(400), rng.random(400)
    counts = [int(build_csr(x, y, 0.1, np.array(box, float))[0][-1])
              for box in ((0, 0, 0, 0), (0, 0, 1, 1))]
    print(json.dumps({"counts": counts, "rejected": compiled.rejected()}))
""")


def brute_counts():
    rng = np.random.default_rng(11)
    x, y = rng.random(400), rng.random(400)
    out = []
    for period in (0.0, 1.0):
        dx, dy = x[:, None] - x[None, :], y[:, None] - y[None, :]
        if period:
            dx -= np.rint(dx)
            dy -= np.rint(dy)
        out.append(int(np.count_nonzero(dx * dx + dy * dy < 0.01)) - 400)
    return out


def env_for(cache: Path) -> dict:
    return {**os.environ, "NUMBA_CACHE_DIR": str(cache)}


def python(args, cache, **kw):
    return subprocess.run([sys.executable, *args], env=env_for(cache), capture_output=True,
                          text=True, **kw)


def search(cache):
    import json
    out = python(["-c", SEARCH], cache)
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def numbers(folder: Path) -> pd.DataFrame:
    """The time series without what names the run."""
    t = pd.read_parquet(folder / "timeseries.parquet")
    return t.drop(columns=["run_id", "attempt"]).reset_index(drop=True)


@pytest.fixture(scope="module")
def warm_run(tmp_path_factory):
    """The reference numbers and a warm cache to damage: RUN and SEARCH on the test session's
    own cache (compiled there once, by a priming child, for every test that needs that code;
    entries of older sources there are compiled again), then a copy of that cache. Cached code is what every run executes, so these
    are also the numbers a cold compile must give (test_a_killed_compile_...)."""
    from shiftbench import compiled
    base = tmp_path_factory.mktemp("warm")
    shared = compiled.root()
    out = python([*RUN, "--output", str(base / "out")], shared)
    assert out.returncode == 0, out.stderr[-2000:]
    search(shared)  # the neighbour search's open and periodic entries, of these sources
    shutil.copytree(shared, base / "cache", ignore=shutil.ignore_patterns(compiled.LOCK_NAME))
    frame = numbers(base / "out")
    frame.attrs["cache"] = str(base / "cache")
    return frame


def checkout_folder(cache: Path) -> Path:
    """This checkout's entries of shiftbench/: numba keys its subfolder on the package's full
    path, so a user's cache may also hold other checkouts' (CI's did: test in /check, the
    developer's in /work)."""
    from numba.core.caching import _CacheLocator
    import shiftbench.neighbors
    return cache / _CacheLocator.get_suitable_cache_subpath(shiftbench.neighbors.__file__)


def search_entries(cache: Path, name: str):
    return sorted(checkout_folder(cache).glob(f"neighbors.{name}-*.nbc"))


@pytest.mark.cold_cache
def test_damaged_entries_are_compiled_again(tmp_path, warm_run):
    """Swapped data files of one function's two entries, then truncated files: the right
    pair counts every time; then `shiftbench cache` shows the folder and clears it."""
    cache = tmp_path / "cache"
    shutil.copytree(warm_run.attrs["cache"], cache)  # warm: only what is damaged compiles
    first = search(cache)
    assert first == {"counts": brute_counts(), "rejected": []}
    files = search_entries(cache, "_count")
    assert len(files) == 2  # one function, two keyed entries: open and periodic
    a, b = files[0].read_bytes(), files[1].read_bytes()
    files[0].write_bytes(b)
    files[1].write_bytes(a)
    # numba links a callee's code into its caller's entry: the swap bites when the caller
    # (_build_csr) compiles again and loads its callees from the cache
    for caller in search_entries(cache, "_build_csr"):
        caller.unlink()
    second = search(cache)
    assert second["counts"] == brute_counts()
    assert second["rejected"], "the swapped entries were loaded as if they were right"
    assert search(cache) == {"counts": brute_counts(), "rejected": []}  # and saved again

    for path in sorted(checkout_folder(cache).glob("neighbors.*.nb[ci]")):
        blob = path.read_bytes()
        path.write_bytes(blob[: len(blob) // 2])
    assert search(cache)["counts"] == brute_counts()

    shown = python(["-m", "shiftbench", "cache"], cache)
    assert shown.returncode == 0
    assert str(cache.resolve()) in shown.stdout and "compiled entries" in shown.stdout
    cleared = python(["-m", "shiftbench", "cache", "clear"], cache)
    assert cleared.returncode == 0 and "cleared" in cleared.stdout
    assert not list(cache.rglob("*.nbc"))


def test_a_caller_compiled_against_cached_parallel_callees_runs_when_loaded(tmp_path,
                                                                           warm_run):
    """The neighbour search's caller lost (deleted, damaged, or not yet written by a
    concurrent compile) while its parallel callees stay cached: it compiles against the
    loaded callees, and the entry it saves no longer starts numba's threads. Loaded in the
    next process it crashed with a segmentation fault (numba issues #4807, #8578); now every
    process that loads an entry starts them."""
    cache = tmp_path / "cache"
    shutil.copytree(warm_run.attrs["cache"], cache)
    callers = search_entries(cache, "_build_csr")
    assert callers and search_entries(cache, "_count") and search_entries(cache, "_fill")
    for caller in callers:
        caller.unlink()
    assert search(cache)["counts"] == brute_counts()  # compiled against the cached callees
    assert search(cache) == {"counts": brute_counts(), "rejected": []}  # loaded: no signal


@pytest.mark.cold_cache
def test_another_checkouts_entries_are_stale_not_damaged(tmp_path, warm_run):
    """Entries sealed by other sources (another checkout or version of shiftbench writing into
    the same folder, here a faked digest) are compiled again and counted as stale, not as
    damaged; the priming line says so."""
    cache = tmp_path / "cache"
    shutil.copytree(warm_run.attrs["cache"], cache)
    other = ('from shiftbench import compiled\ncompiled._state["digest"] = bytes(32)\n'
             + SEARCH.replace('"rejected": compiled.rejected()',
                              '"rejected": compiled.rejected(), "stale": compiled.stale()'))
    first = python(["-c", other], cache)
    got = json.loads(first.stdout.strip().splitlines()[-1])
    assert got["counts"] == brute_counts()
    assert got["rejected"] and sorted(got["stale"]) == sorted(got["rejected"]), got
    from shiftbench.priming import _rejected_note
    line = _rejected_note(3, 3)
    assert "other sources" in line and "damaged" not in line
    assert "1 damaged" in _rejected_note(4, 3)


def test_an_edit_elsewhere_invalidates_the_entry(tmp_path):
    """numba keys an entry on its own file only; the seal adds every source file, so a
    kernel inlined from another module cannot keep running its old code."""
    from shiftbench import compiled
    key = ("sig", ("magic",), ("a", "b"))
    blob = compiled._seal(key, b"payload")
    assert compiled._unseal(key, blob) == (b"payload", None)
    assert compiled._unseal(("other",) + key[1:], blob) == (None, "damaged")
    assert compiled._unseal(key, blob[:-1] + b"X") == (None, "damaged")
    compiled._state["digest"], saved = bytes(32), compiled._state["digest"]
    try:
        assert compiled._unseal(key, blob) == (None, "stale")  # intact, of other sources
    finally:
        compiled._state["digest"] = saved


def wait_for(predicate, seconds=300.0):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.05)
    return False


def children(pid: int) -> list[int]:
    try:
        text = Path(f"/proc/{pid}/task/{pid}/children").read_text()
    except OSError:
        return []
    return [int(c) for c in text.split()]


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0]
    except OSError:
        return False
    return state != "Z"


def test_a_later_run_loads_the_same_numbers(tmp_path, warm_run):
    """A run with the cache warm (code loaded, nothing compiled) agrees bit for bit."""
    cache = tmp_path / "cache"
    shutil.copytree(warm_run.attrs["cache"], cache)
    out = python([*RUN, "--output", str(tmp_path / "later")], cache)
    assert out.returncode == 0, out.stderr[-2000:]
    pd.testing.assert_frame_equal(numbers(tmp_path / "later"), warm_run, check_exact=True)


@pytest.mark.cold_cache
@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="needs Linux /proc")
def test_a_killed_compile_then_two_first_runs_at_once(tmp_path, warm_run):
    """A compile killed half-way (SIGKILL to its whole process group) leaves nothing that
    loads; two runs started at once on what it left both give the serial numbers."""
    cache = tmp_path / "cache"
    proc = subprocess.Popen([sys.executable, *RUN, "--output", str(tmp_path / "killed")],
                            env=env_for(cache), start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    # half-way: some entries written, the compile still going
    assert wait_for(lambda: len(list(cache.rglob("*.nbc"))) >= 8 or proc.poll() is not None)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not (tmp_path / "killed" / "timeseries.parquet").exists()
    procs = [subprocess.Popen([sys.executable, *RUN, "--output", str(tmp_path / f"run{k}")],
                              env=env_for(cache), stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for k in (0, 1)]
    outs = [p.communicate() for p in procs]
    for p, (_, err) in zip(procs, outs):
        assert p.returncode == 0, err[-2000:]
    for k in (0, 1):
        pd.testing.assert_frame_equal(numbers(tmp_path / f"run{k}"), warm_run, check_exact=True)


@pytest.mark.cold_cache
@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="needs Linux /proc")
def test_ctrl_c_during_priming_stops_the_compile(tmp_path):
    cache = tmp_path / "cache"
    proc = subprocess.Popen([sys.executable, *RUN, "--output", str(tmp_path / "stopped")],
                            env=env_for(cache), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    assert wait_for(lambda: children(proc.pid) or proc.poll() is not None)
    primer = children(proc.pid)
    assert primer, "the run ended before it primed the cache"
    time.sleep(1.0)  # the child is compiling now
    proc.send_signal(signal.SIGINT)  # to the parent alone: the harder case
    proc.communicate(timeout=120)
    assert proc.returncode == 130
    assert wait_for(lambda: not alive(primer[0]), 10), "the priming child outlived its parent"
    assert not (tmp_path / "stopped" / "timeseries.parquet").exists()
    # what it left loads as a fresh compile would: test_a_killed_compile_then_two_first_...


CRASHING_CHECK = """
import os, signal
from pathlib import Path
from shiftbench import hookimpl
from shiftbench.selfcheck import CompiledCheck

def crash():
    # "entry": a damaged entry of the cache this process uses kills it; "code": it always does
    damaged = (Path(os.environ["NUMBA_CACHE_DIR"]) / "plugins_0" / "damaged.1.nbc").exists()
    if os.environ["CRASH"] == "code" or damaged:
        os.kill(os.getpid(), signal.SIGSEGV)
    return [], []

@hookimpl
def shiftbench_compiled_checks():
    return [CompiledCheck("crashing family", crash)]
"""


@pytest.mark.cold_cache
@pytest.mark.parametrize("crash", ["entry", "code"])
def test_a_crash_clears_the_cache_only_when_the_cache_causes_it(tmp_path, warm_run, crash):
    """A crash in the priming child runs it again on an empty cache of its own: a crash that
    the cache causes (a damaged entry) clears numba's files, and the check then passes; a
    crash of the plugin's code (also on the empty cache) names the plugin and the stage,
    clears nothing and skips that check. A file of someone else's in the folder survives
    both."""
    cache = tmp_path / "cache"
    shutil.copytree(warm_run.attrs["cache"], cache)  # warm: only the retry compiles
    (cache / "plugins_0").mkdir()
    (cache / "plugins_0" / "damaged.1.nbc").write_text("")
    (cache / "thesis.tex").write_text("mine")
    entries = set(cache.rglob("*.nbc"))
    plugins = tmp_path / "plugins"
    plugins.mkdir()
    (plugins / "crashing.py").write_text(CRASHING_CHECK)
    out = subprocess.run([sys.executable, "-m", "shiftbench", "check-plugin", "no_shifting",
                          "--plugins-dir", str(plugins)],
                         env={**env_for(cache), "CRASH": crash}, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "Traceback" not in out.stderr and "passed" in out.stdout
    assert (cache / "thesis.tex").read_text() == "mine"
    if crash == "entry":
        assert "crashed the process (signal 11); cleared the cache" in out.stderr, out.stderr
        assert not (cache / "plugins_0").exists()  # it held numba's files only
    else:
        assert "cleared the cache" not in out.stderr
        line = next(ln for ln in out.stderr.splitlines() if "also on an empty cache" in ln)
        assert "during the self-check's 'crashing family'" in line and "crashing.py" in line
        assert "that check is skipped" in line
        assert entries <= set(cache.rglob("*.nbc"))  # nothing cleared (check-plugin adds some)


CRASHING_SHIFTER = """
import os, signal
from shiftbench import Shifter, hookimpl

class Crasher(Shifter):
    name = "crasher"
    description = "kills its process with SIGSEGV when it shifts"

    def shift(self, state, ctx):
        os.kill(os.getpid(), signal.SIGSEGV)

@hookimpl
def shiftbench_register_shifters():
    return [Crasher]
"""


@pytest.mark.cold_cache
def test_a_plugin_that_crashes_its_warm_up_fails_alone(tmp_path, warm_run):
    """A shifter that kills the process in its warm-up: its run is failed with a reason
    naming it and the stage, the other method runs, the cache is not cleared."""
    cache = tmp_path / "cache"
    shutil.copytree(warm_run.attrs["cache"], cache)
    entries = set(cache.rglob("*.nbc"))
    plugins = tmp_path / "plugins"
    plugins.mkdir()
    (plugins / "crashing.py").write_text(CRASHING_SHIFTER)
    out = python(["-m", "shiftbench", "run", "oscillating_droplet", "--dx", "0.1", "--t-end",
                  "0.3", "--shifter", "crasher", "--shifter", "no_shifting", "--threads", "1",
                  "--quiet", "--plugins-dir", str(plugins), "--output", str(tmp_path / "out")],
                 cache)
    assert "Traceback" not in out.stderr, out.stderr[-2000:]
    assert "cleared the cache" not in out.stderr
    summary = pd.read_parquet(tmp_path / "out" / "summary.parquet").set_index("shifter")
    assert summary.loc["no_shifting", "status"] == "completed"
    assert summary.loc["crasher", "status"] == "failed"
    reason = summary.loc["crasher", "reason"]
    assert "the warm-up of oscillating_droplet with crasher" in reason, reason
    assert "shifter 'crasher'" in reason and "crashing.py" in reason
    assert entries <= set(cache.rglob("*.nbc"))  # nothing cleared


SPINNING_SHIFTER = """
import numpy as np
from numba import njit
from shiftbench import Shifter, hookimpl

@njit
def spin(x):
    while x[0] >= 0.0:  # never false: held in compiled code, where no alarm reaches
        x[0] += 1.0
    return x[0]

class Spinner(Shifter):
    name = "spinner"
    description = "loops for ever in compiled code when it shifts"

    def shift(self, state, ctx):
        spin(np.zeros(1))

@hookimpl
def shiftbench_register_shifters():
    return [Spinner]
"""


@pytest.mark.cold_cache
def test_a_plugin_held_in_compiled_code_in_its_warm_up_is_bounded_by_the_timeout(tmp_path,
                                                                                 warm_run):
    """--timeout bounds the warm-up even where the child's alarm cannot reach (a compiled
    loop): the child is ended, that plugin's run fails with the reason, the other runs, the
    cache is kept. (10 s: room for the other method's run on a busy machine.)"""
    cache = tmp_path / "cache"
    shutil.copytree(warm_run.attrs["cache"], cache)
    plugins = tmp_path / "plugins"
    plugins.mkdir()
    (plugins / "spinning.py").write_text(SPINNING_SHIFTER)
    begun = time.monotonic()
    out = python(["-m", "shiftbench", "run", "oscillating_droplet", "--dx", "0.1", "--t-end",
                  "0.3", "--shifter", "spinner", "--shifter", "no_shifting", "--threads", "1",
                  "--quiet", "--timeout", "10", "--plugins-dir", str(plugins), "--output",
                  str(tmp_path / "out")], cache, timeout=120)
    assert time.monotonic() - begun < 90
    assert "Traceback" not in out.stderr and "cleared the cache" not in out.stderr, out.stderr
    summary = pd.read_parquet(tmp_path / "out" / "summary.parquet").set_index("shifter")
    assert summary.loc["no_shifting", "status"] == "completed"
    reason = summary.loc["spinner", "reason"]
    assert summary.loc["spinner", "status"] == "failed", reason
    assert "did not finish within the time limit of 10 s" in reason and "spinning.py" in reason


def test_cache_clear_removes_numbas_files_only(tmp_path, warm_run):
    """`cache clear` deletes numba's index and data files and the check record, never a
    file or folder of someone else's (a thesis beside the cache, a folder inside it)."""
    cache = tmp_path / "cache"
    shutil.copytree(warm_run.attrs["cache"], cache)
    (cache / "thesis.tex").write_text("mine")
    (cache / "sub").mkdir()
    (cache / "sub" / "notes.txt").write_text("mine too")
    (cache / "sub" / "x.1.nbc").write_text("")  # numba's name: goes; the folder stays
    assert python(["-m", "shiftbench", "cache"], cache).stdout.count("not numba's") == 1
    out = python(["-m", "shiftbench", "cache", "clear"], cache)
    assert out.returncode == 0, out.stderr
    assert not list(cache.rglob("*.nbc")) and not list(cache.rglob("*.nbi"))
    assert (cache / "thesis.tex").read_text() == "mine"
    assert (cache / "sub" / "notes.txt").read_text() == "mine too"
    assert not (cache / "sub" / "x.1.nbc").exists()


SCOPED_CHECK = textwrap.dedent("""
    import json
    from shiftbench import selfcheck
    from shiftbench.registry import load
    from shiftbench.simulation import warm_up
    from shiftbench.spec import RunSpec, build_components
    reg, out = load(), {}
    for case in ("oscillating_droplet", "taylor_green"):
        warm_up(*build_components(reg, RunSpec(case, "no_shifting")))
        result = selfcheck.run(reg, compiled_only=True)
        out[case] = {"ok": result["ok"], "skipped": result["skipped"], "checks": result["checks"]}
    print(json.dumps(out))
""")


def test_the_self_check_covers_what_the_runs_compiled():
    """The priming child's check skips families its runs did not compile (an open droplet
    run compiles no periodic search and no implicit system) and checks them once a run
    compiles them (a periodic Taylor-Green run); nothing it checks fails."""
    import json
    out = subprocess.run([sys.executable, "-c", SCOPED_CHECK], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr[-2000:]
    seen = json.loads(out.stdout.strip().splitlines()[-1])
    droplet, periodic = seen["oscillating_droplet"], seen["taylor_green"]
    assert droplet["ok"] and periodic["ok"]
    assert {"neighbour search, periodic", "kernel sums, periodic",
            "implicit system: blocks and CG"} <= set(droplet["skipped"])
    assert "neighbour search, open" not in droplet["skipped"]
    assert "neighbour search, periodic" not in periodic["skipped"]
    assert "kernel sums, periodic" not in periodic["skipped"]
    assert periodic["checks"] > droplet["checks"]


@pytest.mark.parametrize("record", ['[1, 2]', '"text"', '{"ok": true, "failed": 5, "seconds": "x"}',
                                    '{"when": [], "checks": {}, "ok": false, "failed": [1]}'])
def test_a_check_record_of_another_shape_is_one_line(tmp_path, record):
    """`shiftbench cache` with a valid-JSON last-check.json that shiftbench did not write: a
    line that says so, exit 0, no traceback."""
    cache = tmp_path / "cache"
    cache.mkdir()
    (cache / "last-check.json").write_text(record)
    out = python(["-m", "shiftbench", "cache"], cache)
    assert out.returncode == 0 and "Traceback" not in out.stderr, out.stderr
    assert "check:" in out.stdout


HOLD_LOCK = textwrap.dedent("""
    import sys, time
    from filelock import FileLock
    from shiftbench import compiled
    lock = FileLock(str(compiled.root() / compiled.LOCK_NAME))
    lock.acquire()
    print("held", flush=True)
    sys.stdin.read()  # until the test closes our stdin: no timing to guess
""")


def test_cache_clear_waits_for_a_compile_under_way(tmp_path):
    """A compile holds the write lock for its whole priming: `cache clear` says it waits,
    then clears once the lock is free (before: a silent wait of up to 15 minutes)."""
    cache = tmp_path / "cache"
    cache.mkdir()
    (cache / "x.1.nbc").write_text("")
    holder = subprocess.Popen([sys.executable, "-c", HOLD_LOCK], env=env_for(cache),
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    assert holder.stdout.readline().strip() == "held"
    clear = subprocess.Popen([sys.executable, "-m", "shiftbench", "cache", "clear"],
                             env=env_for(cache), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True)
    try:
        said = clear.stderr.readline()  # the wait is said before anything is cleared
        assert "waiting for another shiftbench process that is compiling" in said, said
        assert (cache / "x.1.nbc").exists() and clear.poll() is None
    finally:
        holder.communicate("")  # the compile "ends": the lock is free
    out, err = clear.communicate(timeout=120)
    assert clear.returncode == 0, err
    assert not err.strip() and "cleared" in out  # one line in all
    assert not (cache / "x.1.nbc").exists()


UNLOCKABLE = textwrap.dedent("""
    import json, sys
    from filelock import FileLock
    from shiftbench import compiled
    from shiftbench.runner import _provenance
    held = FileLock(str(compiled.root() / compiled.LOCK_NAME))  # another writer's
    if sys.argv[2] == "held":
        held.acquire()
    compiled.WRITE_WAIT = 0.2
    sys.path.insert(0, sys.argv[1])
    import tiny
    values = [tiny.add_one(1.0), tiny.twice(2.0)]
    print(json.dumps({"values": values, "uncached": compiled.uncached(),
                      "summary": _provenance()["cache_uncached"]}))
""")

TINY = """
from numba import njit

@njit(cache=True)
def add_one(x):
    return x + 1.0

@njit(cache=True)
def twice(x):
    return 2.0 * x
"""


def test_a_cache_whose_lock_is_held_runs_uncached_and_says_so(tmp_path):
    """A write lock another process holds past WRITE_WAIT: the code runs (compiled in the
    process), one line on stderr says it was not cached, the summary's cache_uncached says
    why, the process waits once, not per entry; with the lock free the entries are saved."""
    cache, code = tmp_path / "cache", tmp_path / "code"
    code.mkdir()
    (code / "tiny.py").write_text(TINY)
    held = python(["-c", UNLOCKABLE, str(code), "held"], cache)
    assert held.returncode == 0, held.stderr[-2000:]
    got = json.loads(held.stdout.strip().splitlines()[-1])
    assert got["values"] == [2.0, 4.0]
    assert len(got["uncached"]) == 2 and "held by another process" in got["summary"]
    assert got["summary"].count("held by another process") == 1  # one reason, said once
    lines = held.stderr.strip().splitlines()
    assert len(lines) == 1 and "could not be written" in lines[0], held.stderr
    assert not list(cache.rglob("tiny.*.nbc"))
    free = python(["-c", UNLOCKABLE, str(code), "free"], cache)
    got = json.loads(free.stdout.strip().splitlines()[-1])
    assert got["uncached"] == [] and got["summary"] == "" and not free.stderr.strip()
    assert len(list(cache.rglob("tiny.*.nbc"))) == 2

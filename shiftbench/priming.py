"""Compiling before timing: a child process compiles the runs' numba code into the cache
and checks it (shiftbench/selfcheck.py), so that every run of an invocation loads the same
machine code (docs/compiled-code.md)."""
from __future__ import annotations

import contextlib
import json
import os
import queue
import subprocess
import sys
import threading

from shiftbench import compiled, signals
from shiftbench.simulation import warm_up
from shiftbench.spec import RunSpec, build_components


def config_key(spec: RunSpec) -> str:
    """What the priming child compiles a run for (its case, solver, shifter and parameters)."""
    return json.dumps([spec.case, spec.case_params, spec.solver, spec.solver_params,
                       spec.shifter, spec.shifter_params], sort_keys=True, default=str)


def prime_cache(specs: list[RunSpec], plugins_dirs=(), note=None,
                timeout: float | None = None) -> dict[str, str]:
    """Compile the numba code of these runs in a child process, so that this process loads
    it from numba's cache, and check the compiled code there (shiftbench.selfcheck).

    Freshly compiled and cached code differ at round-off (fast-math reassociation), so
    without this the first invocation after a cache wipe would give other numbers than
    every later one. The child holds the cache's write lock throughout and dies with this
    process. If it crashes (a signal), the same child runs once more on an empty cache of
    its own: if it crashes there too, the code is at fault, not the cache, and the stage
    names the plugin (a warm-up: that configuration is returned, its runs must not run in
    this process; a plugin's compiled check: it is skipped), nothing is cleared, and the
    other configurations are primed. Only a crash that the cache causes, or a failed check,
    clears the cache (numba's files only, compiled.clear) and runs the child once more; a
    second such failure raises compiled.CacheError. A child that fails in another way costs
    nothing: this process then compiles for itself and reports the plugin's error in its
    run. ``note(text)`` receives the one-line messages (stderr); ``timeout`` [s] limits each
    warm-up as it limits each run. Returns {config_key: why} of the configurations that
    crashed."""
    if note is None:
        def note(text):
            print(f"shiftbench: {text}", file=sys.stderr, flush=True)
    configs = list({config_key(s): 0 for s in specs})
    folder = compiled.root()
    # nothing to compile or check: the same sources and settings primed these configurations
    # and passed (a plugin from a file is outside the source digest: always primed)
    if not plugins_dirs and _only_built_in_plugins() and compiled.already_primed(configs):
        return {}
    fresh = not compiled.compiled_for_this_source()
    if fresh:
        note(f"compiling the solver and the shifters for {len(configs)} configuration(s) into "
             f"{folder}, then checking them: the first run after an install, an edit or "
             "a cleared cache (0.5-1 min on 2 cores, measured; later runs load it in "
             "seconds)")
    crashed: dict[str, str] = {}
    skip: list[str] = []
    cleared = False
    while True:
        todo = [c for c in configs if c not in crashed]
        outcome = _run_prime_child(todo, plugins_dirs, note, timeout, skip, verbose=fresh)
        if outcome is None:
            return crashed
        if outcome.get("hung"):  # a loop no cache makes: the plugin's, without a retry
            why = f"{outcome['what']} during {outcome['stage']['text']}: the code of " \
                  f"{outcome['stage']['owner']}"
            crashed[todo[outcome["stage"]["config"]]] = why
            note(f"{why}; its runs are failed, the others run")
            continue
        if outcome.get("stage") and not outcome["cache_ok"]:
            again = _on_empty_cache(todo, plugins_dirs, timeout, skip)
            if again is not None and again.get("stage") == outcome["stage"]:
                why = (f"{outcome['what']} during {outcome['stage']['text']}, also on an "
                       f"empty cache: the code of {outcome['stage']['owner']}, not numba's "
                       "cache (nothing cleared)")
                if "config" in outcome["stage"]:
                    crashed[todo[outcome["stage"]["config"]]] = why
                    note(f"{why}; its runs are failed, the others run")
                    continue
                if "check" in outcome["stage"]:
                    skip.append(outcome["stage"]["check"])
                    note(f"{why}; that check is skipped")
                    continue
                raise compiled.CacheError(f"the priming child {why}")
        if cleared:
            raise compiled.CacheError(
                f"the compiled code {outcome['what']}, also after clearing numba's cache "
                f"{folder} (remove that folder by hand, or report the numbers to the "
                "developers)")
        note(f"the compiled code in numba's cache {folder} {outcome['what']}; cleared the "
             "cache, compiling again")
        compiled.clear()
        cleared = True


def _on_empty_cache(configs, plugins_dirs, timeout, skip) -> dict | None:
    """The priming child's outcome on an empty cache folder of its own (removed after)."""
    import tempfile
    with tempfile.TemporaryDirectory(prefix="shiftbench-prime-") as empty:
        return _run_prime_child(configs, plugins_dirs, lambda text: None, timeout, skip,
                                cache=empty)


def _only_built_in_plugins() -> bool:
    """No installed plugin package besides shiftbench itself: every compiled source is in
    compiled.source_digest (a third-party package's edits are not)."""
    from importlib import metadata
    from shiftbench.registry import GROUP, _autoload_disabled
    if _autoload_disabled():
        return True
    return all(ep.dist is not None and ep.dist.metadata["Name"] == "shiftbench"
               for ep in metadata.entry_points(group=GROUP))


def _run_prime_child(configs, plugins_dirs, note, timeout, skip=(), verbose=False,
                     cache=None) -> dict | None:
    """Run the priming child; None if it passed or failed harmlessly, else why it failed:
    {"what": text, "stage": the stage it crashed in or None, "cache_ok": False}.
    ``verbose``: say each stage as it starts (while compiling, when stages take long);
    ``cache``: a numba cache folder other than this process's."""
    code = ("import sys, json\nfrom shiftbench.priming import _prime_child\n"
            "_prime_child(int(sys.argv[1]), *map(json.loads, sys.argv[2:]))")
    env = None if cache is None else {**os.environ, "NUMBA_CACHE_DIR": str(cache)}
    proc = subprocess.Popen([sys.executable, "-c", code, str(os.getpid()), json.dumps(configs),
                             json.dumps([str(d) for d in plugins_dirs]), json.dumps(timeout),
                             json.dumps(list(skip))],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                            env=env)
    stage, result = {"text": "start-up", "owner": "shiftbench or a plugin it imports"}, None
    lines = _lines_of(proc.stdout)
    # the child's own alarm ends a warm-up over the time limit unless compiled code holds
    # it: then this process ends the child a little later, and the plugin's runs fail
    patience = None if not timeout else timeout + 5.0 + 0.1 * timeout
    try:
        while True:
            try:
                line = lines.get(timeout=patience if "config" in stage else None)
            except queue.Empty:
                proc.kill()
                proc.wait()
                return {"what": f"did not finish within the time limit of {timeout:g} s "
                                "(held in compiled code)", "stage": stage, "cache_ok": True,
                        "hung": True}
            if line is None:
                break
            kind, _, text = line.rstrip("\n").partition(" ")
            if kind == "stage":
                stage = json.loads(text)
                if verbose:
                    note(f"compiling: {stage['text']}")
            elif kind == "note":
                note(text)
            elif kind == "result":
                result = json.loads(text)
                break  # done: a thread a plugin left running must not keep us waiting
        try:
            proc.wait(timeout=30 if result is not None else None)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    except BaseException:  # Ctrl-C: no compile outlives this process's wish
        proc.kill()
        proc.wait()
        raise
    if result is not None:
        if result.get("uncached"):  # the runs will not find the code: say it once, here
            compiled.not_cached(result["uncached"][0], lock=compiled.LOCK_LOST in
                                result["uncached"][0])
        if result["rejected"]:
            note(_rejected_note(len(result["rejected"]), int(result.get("stale", 0))))
        if result["ok"]:
            return None
        name, why = result["failed"][0]
        more = f" (and {len(result['failed']) - 1} more)" if len(result["failed"]) > 1 else ""
        return {"what": f"failed its self-check: {name}: {why}{more}", "stage": None,
                "cache_ok": False}
    if proc.returncode < 0:
        return {"what": f"crashed the process (signal {-proc.returncode})", "stage": stage,
                "cache_ok": False}
    return None


def _lines_of(stream) -> queue.Queue:
    """The lines of ``stream`` as a thread reads them, then None: a read that can time out."""
    lines: queue.Queue = queue.Queue()

    def read():
        for line in stream:
            lines.put(line)
        lines.put(None)
    threading.Thread(target=read, daemon=True).start()
    return lines


def _say(kind: str, text: str) -> None:
    print(kind, text, flush=True)


def _prime_child(parent: int, configs: list[str], plugins_dirs: list[str],
                 timeout: float | None = None, skip: list[str] = ()) -> None:
    from shiftbench import selfcheck
    from shiftbench.registry import load
    compiled.die_with_parent(parent)
    registry = load(plugins_dirs)

    def owner(kind, name):
        entry = registry.entries.get(kind, {}).get(name)
        return f"{kind[:-1]} '{name}' [{entry.origin if entry else 'unknown'}]"

    from filelock import Timeout
    with contextlib.ExitStack() as held:
        try:  # the whole priming is one writer: the entries and their self-check go together
            held.enter_context(compiled.writer(wait=compiled.WRITE_WAIT,
                                               note=lambda text: _say("note", text)))
        except Timeout:  # a stuck writer elsewhere: compile and check here, uncached
            compiled.lock_lost()
        for k, text in enumerate(configs):
            case, case_params, solver, solver_params, shifter, shifter_params = json.loads(text)
            _say("stage", json.dumps({
                "text": f"the warm-up of {case} with {shifter}", "config": k,
                "owner": f"{owner('shifters', shifter)} or {owner('cases', case)}"}))
            try:
                with signals.time_limit(timeout):
                    warm_up(*build_components(registry, RunSpec(
                        case, shifter, solver, case_params, solver_params, shifter_params)))
            except BaseException:  # a plugin's exit or hang too: the parent's run reports it
                pass

        def check_stage(name, plugin):
            _say("stage", json.dumps({
                "text": f"the self-check's {name!r}", "check": name,
                "owner": f"plugin '{plugin}' [{registry.origins.get(plugin, plugin)}]"}))
        result = selfcheck.run(registry, compiled_only=True, stage=check_stage, skip=skip)
        result["rejected"] = compiled.rejected()
        result["stale"] = len(compiled.stale())
        result["uncached"] = compiled.uncached()
        compiled.record_check(result, primed=configs)
    _say("result", json.dumps(result))
    sys.stdout.flush()
    os._exit(0)  # done: a thread a plugin started must not keep this process alive


def _rejected_note(rejected: int, stale: int) -> str:
    """The line about cache entries compiled again: other sources' (harmless) and damaged."""
    parts = []
    if stale:
        parts.append(f"{stale} entries compiled from other sources (another checkout or version "
                     "of shiftbench using the same folder)")
    if rejected - stale:
        parts.append(f"{rejected - stale} damaged entries")
    return f"numba's cache {compiled.root()}: {' and '.join(parts)} were compiled again"

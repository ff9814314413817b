"""The `shiftbench` command as the tests start it: a process of its own, forked from a server
that has already imported the heavy libraries the command needs.

Each test that calls the command gets a real process (its own pid, exit code, signal
handlers, standard streams; `os._exit` ends it, not the test), as with ``subprocess.run``.
The difference is where it starts: the standard library's multiprocessing "forkserver"
imports pandas, pyarrow, scipy and matplotlib once, and each command forks from it. Measured
on the 2-core test machine: a warm-cache `shiftbench run` of the smallest droplet, 2.2-2.7 s
as ``python -m shiftbench``, 0.8-1.1 s forked; `shiftbench list`, 0.7 s and 0.33 s. The
quick test command starts about 250 of them.

numba and shiftbench are not preloaded: both read the environment when imported (numba its
``NUMBA_*`` variables, shiftbench its cache folder and kernel), and a test may give the
command an environment of its own. Tests of what only a fresh interpreter shows (a closed
standard stream, Ctrl-C while priming, a bare ``python -m shiftbench``) start one themselves.
"""
from __future__ import annotations

import json
import multiprocessing
import os
import subprocess
import sys
import tempfile
from pathlib import Path

#: imported once by the fork server (none of them reads NUMBA_* or SHIFTBENCH_* variables)
PRELOAD = ["pandas", "pyarrow.parquet", "scipy.integrate", "scipy.optimize", "matplotlib"]

_context = None
_base_path = None


def _fresh_sys_path() -> list[str]:
    """sys.path of a fresh interpreter without PYTHONPATH, script folder excluded (the
    forked process rebuilds its own from its working directory and PYTHONPATH)."""
    global _base_path
    if _base_path is None:
        env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
        probe = "import sys, json; print(json.dumps(sys.path[1:]))"
        out = subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True,
                             text=True, check=True)
        _base_path = json.loads(out.stdout)
    return _base_path


def _forkserver():
    global _context
    if _context is None:
        _context = multiprocessing.get_context("forkserver")
        _context.set_forkserver_preload(PRELOAD)
    return _context


def _command(argv, env, cwd, base_path, out_path, err_path):
    """In the forked process: the console script's entry point with these streams, this
    environment and working directory, and the sys.path `python -m` would start with."""
    for fd, path in ((1, out_path), (2, err_path)):
        target = os.open(path, os.O_WRONLY)
        os.dup2(target, fd)
        os.close(target)
    os.environ.clear()
    os.environ.update(env)
    if cwd is not None:
        os.chdir(cwd)
    extra = [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p]
    sys.path[:] = [os.getcwd(), *extra, *base_path]
    sys.argv = ["shiftbench", *argv]
    from shiftbench.cli import entry
    entry()  # ends the process with the command's exit code


def shiftbench(*args, env: dict | None = None, cwd=None,
               timeout: float = 600.0) -> subprocess.CompletedProcess:
    """Run ``shiftbench ARGS`` like ``subprocess.run([..., "-m", "shiftbench", *args],
    capture_output=True, text=True, timeout=timeout)``: the exit code (negative: the signal
    that ended it), standard output and error as text."""
    argv = [str(a) for a in args]
    with tempfile.TemporaryDirectory(prefix="shiftbench-command-") as tmp:
        out_path, err_path = Path(tmp) / "stdout", Path(tmp) / "stderr"
        out_path.touch()
        err_path.touch()
        proc = _forkserver().Process(
            target=_command,
            args=(argv, dict(os.environ if env is None else env),
                  None if cwd is None else str(cwd), _fresh_sys_path(), str(out_path),
                  str(err_path)))
        proc.start()
        proc.join(timeout)
        if proc.exitcode is None:
            proc.kill()
            proc.join()
            raise subprocess.TimeoutExpired(["shiftbench", *argv], timeout,
                                            out_path.read_text(), err_path.read_text())
        return subprocess.CompletedProcess(["shiftbench", *argv], proc.exitcode,
                                           out_path.read_text(), err_path.read_text())

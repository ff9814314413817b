"""Particle snapshots as VTK files for ParaView: one ``.vtu`` point file per run and instant
(written with meshio) and one ``.pvd`` time series per run.

Every field of a snapshot becomes a point field (velocity as a 3-vector when u and v are
there, the shift likewise; masks as 0/1 integers); wall particles, when the snapshot has
them, go to a ``.vtu`` of their own (``<series>_walls_t<time>.vtu``) in the same series.
"""
from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from shiftbench import results

#: the positions and the vector components a snapshot holds (the rest are scalar fields)
_COORDS = ("x", "y")
_VECTORS = {"velocity": ("u", "v"), "shift": ("shift_x", "shift_y")}
_WALLS = ("wall_x", "wall_y")


def _points(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    return np.column_stack([x, y, np.zeros_like(x)]).astype(np.float64)


def _write(path: Path, points: np.ndarray, fields: dict[str, np.ndarray]) -> None:
    import meshio
    cells = [("vertex", np.arange(len(points)).reshape(-1, 1))]
    mesh = meshio.Mesh(points, cells, point_data=fields)
    # a fresh temporary file renamed over path: a reader never sees half a file, and a
    # planted link at either name is replaced, never written through
    results.write_atomic(path, lambda tmp: meshio.write(tmp, mesh, file_format="vtu"))


def _fields(snap: dict) -> dict[str, np.ndarray]:
    out = {}
    for name, (a, b) in _VECTORS.items():
        if a in snap and b in snap:
            out[name] = np.column_stack([snap[a], snap[b], np.zeros_like(snap[a])]).astype(np.float64)
    taken = set(_COORDS) | set(_WALLS) | {c for pair in _VECTORS.values() for c in pair}
    for key, value in snap.items():
        value = np.asarray(value)
        if key in taken or value.ndim != 1 or len(value) != len(snap["x"]):
            continue  # a case's own arrays of another length (profiles) stay in the .npz
        out[key] = value.astype(np.int8) if value.dtype == bool else value.astype(np.float64)
    return out


def series_names(summary) -> dict[str, str]:
    """The file stem of each run's series: case, method label, dx and repetition, as a reader
    names the run (``CASE.LABEL.dxDX.rREPEAT``, a variant's brackets written as ``_``); the
    run id where two runs would share a name or a table lacks the columns."""
    if summary is None or not {"case", "label", "dx", "repeat"} <= set(summary.columns):
        return {}
    names = {}
    for row in summary.itertuples():
        label = re.sub(r"[^\w.=,+-]+", "_", str(row.label)).strip("_")
        names[row.run_id] = re.sub(r"\.{2,}", ".",
                                   f"{row.case}.{label}.dx{row.dx:g}.r{row.repeat}")
    taken = list(names.values())
    return {run: (name if taken.count(name) == 1 else run) for run, name in names.items()}


def export_vtk(results_dir: Path, out: Path | None = None, note=None) -> list[Path]:
    """Write every snapshot of ``results_dir`` as VTU files and a PVD series per run into
    ``out`` (default results_dir/vtk); returns the .pvd files. Only the attempt the summary
    names is written; a damaged snapshot file is skipped and ``note(text)`` told."""
    results_dir = Path(results_dir)
    out = Path(out) if out is not None else results_dir / "vtk"
    folder = results_dir / results.SNAPSHOTS
    series = []
    summary = results.read_summary(results_dir)
    # the attempt each run's summary row names: a snapshot of another attempt is not its
    attempts = ({} if summary is None or "attempt" not in summary.columns
                else dict(zip(summary["run_id"], summary["attempt"])))
    stems = series_names(summary)
    for npz in sorted(folder.glob("*.npz")) if folder.exists() else []:
        run_id = npz.stem
        if summary is not None and run_id not in attempts:
            continue  # no run of this folder: a leftover, not exported
        attempt = attempts.get(run_id)
        try:
            instants = results.snapshot_times(npz)
        except results.DamagedTable as exc:
            if note is not None:
                note(f"{exc}: skipped")
            continue
        results.real_folder(out)
        root = ET.Element("VTKFile", type="Collection", version="0.1")
        coll = ET.SubElement(root, "Collection")
        for t in instants:
            snap = results.load_snapshot(results_dir, run_id, t,
                                         attempt if isinstance(attempt, str) else None)
            if not snap or "x" not in snap:
                continue
            name = f"{stems.get(run_id, run_id)}_t{t:g}.vtu"
            _write(out / name, _points(snap["x"], snap["y"]), _fields(snap))
            ET.SubElement(coll, "DataSet", timestep=f"{t:g}", part="0", file=name)
            if all(k in snap for k in _WALLS):
                walls = f"{stems.get(run_id, run_id)}_walls_t{t:g}.vtu"
                _write(out / walls, _points(snap["wall_x"], snap["wall_y"]), {})
                ET.SubElement(coll, "DataSet", timestep=f"{t:g}", part="1", file=walls)
        if len(coll):
            pvd = out / f"{stems.get(run_id, run_id)}.pvd"
            results.write_atomic(pvd, lambda tmp: ET.ElementTree(root).write(
                tmp, xml_declaration=True, encoding="utf-8"))
            series.append(pvd)
    return series

"""A Monte Carlo run on disk: nothing finished is lost, nothing finished is run twice
(docs/montecarlo.md §3).

Layout of a run folder::

    run.json                  what the run is (samples, chunk size, seed, horizon, outputs...):
                              a rerun with other settings is refused, naming the field
    order.npy                 the sample ids in run order (only when grouped by an estimate)
    chunks/000012.npz         chunk 12's results: ids, status, reason, failed_at, num_steps,
                              "in.<name>" and "out.<name>" arrays (one row per sample)
    manifest.jsonl            one JSON line per finished chunk (manifest.p<k>.jsonl: process k)
    log.txt                   one line per chunk in words (log.p<k>.txt: process k)
    summary.json              the statistics of the finished run

A chunk file is written to a temporary name, flushed to disk, then renamed into place
(``os.replace`` is atomic), so a chunk file is either whole or absent whatever kills the run;
the chunk files, not the manifest, say what is finished.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import numpy as np

from ..scene import SceneError

FORMAT = 1
#: the fields of ``run.json`` that a resumed run must match
CHECKED = ("format", "n", "chunk", "seed", "t0", "t1", "ts", "order", "inputs", "outputs", "simulate", "model")


def chunk_file(path: Path, k: int) -> Path:
    return Path(path) / "chunks" / f"{k:06d}.npz"


def _suffix(process: int) -> str:
    return "" if process == 0 else f".p{process}"


def _fsync_dir(path: Path):
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def write_atomic(final: Path, write, process: int = 0):
    """``write(file)`` to a temporary file beside ``final``, flushed, then renamed to ``final``."""
    final = Path(final)
    fd, tmp = tempfile.mkstemp(dir=final.parent, prefix=f"{final.name}.p{process}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, final)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    _fsync_dir(final.parent)


def open_run(path: Path, spec: dict, process: int = 0, write: bool = True) -> dict:
    """Create the run folder (``write``: this process writes ``run.json`` if absent) or check
    that the one there is the same run; returns the stored spec."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise SceneError(f"montecarlo: path '{path}' is a file, not a run folder")
    (path / "chunks").mkdir(parents=True, exist_ok=True)
    meta = path / "run.json"
    if not meta.exists():
        if not write:
            raise SceneError(f"montecarlo: '{meta}' is missing (process 0 writes it)")
        if any((path / "chunks").glob("*.npz")):
            raise SceneError(f"montecarlo: '{path}' holds chunk files but no run.json: not a run this one can "
                             "resume (give another path, or delete the folder)")
        write_atomic(meta, lambda f: f.write(json.dumps(spec, indent=1).encode()), process)
        return spec
    try:
        old = json.loads(meta.read_text())
    except (OSError, ValueError) as exc:
        raise SceneError(f"montecarlo: cannot read '{meta}': {exc}") from None
    for field in CHECKED:
        if _canonical(old.get(field)) != _canonical(spec.get(field)):
            raise SceneError(
                f"montecarlo: '{path}' holds another run: its {field} is {_short(old.get(field))}, this one's "
                f"{_short(spec.get(field))} (give another path, or delete the folder to start over)")
    return old


def _canonical(v):
    return json.loads(json.dumps(v))


def _short(v) -> str:
    s = json.dumps(v)
    return s if len(s) < 120 else s[:117] + "..."


def finished_chunks(path: Path, n_chunks: int) -> set:
    """Indices of the chunks whose files are in place (by name; :func:`read_chunk` reads them)."""
    done = set()
    folder = Path(path) / "chunks"
    if not folder.is_dir():
        return done
    for f in folder.glob("*.npz"):
        try:
            k = int(f.stem)
        except ValueError:
            continue
        if 0 <= k < n_chunks:
            done.add(k)
    return done


def write_chunk(path: Path, k: int, arrays: dict, process: int = 0):
    write_atomic(chunk_file(path, k), lambda f: np.savez(f, **arrays), process)


def read_chunk(path: Path, k: int) -> dict:
    f = chunk_file(path, k)
    try:
        with np.load(f) as z:
            return {name: z[name] for name in z.files}
    except Exception as exc:  # a chunk file is whole by construction: this is disk damage
        raise SceneError(f"montecarlo: chunk file '{f}' cannot be read ({exc}); delete it to rerun that chunk") from None


def append_line(path: Path, name: str, line: str, process: int = 0):
    stem, ext = name.rsplit(".", 1)
    with open(Path(path) / f"{stem}{_suffix(process)}.{ext}", "a") as f:
        f.write(line.rstrip("\n") + "\n")
        f.flush()
        os.fsync(f.fileno())


def read_manifest(path: Path) -> list:
    """Every process's manifest lines (dicts), in file order."""
    out = []
    for f in sorted(Path(path).glob("manifest*.jsonl")):
        for line in f.read_text().splitlines():
            if line.strip():
                out.append(json.loads(line))
    return out


def save_order(path: Path, order: np.ndarray, process: int = 0):
    write_atomic(Path(path) / "order.npy", lambda f: np.save(f, order), process)


def load_order(path: Path):
    f = Path(path) / "order.npy"
    return np.load(f) if f.exists() else None

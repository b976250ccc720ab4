"""Running dispersed rollouts: vmapped chunks, sharded over the devices, written to disk chunk by
chunk, resumed where they stopped, and shared between the processes of a ``jax.distributed``
job (docs/montecarlo.md §2-3, §5).

Sample ``i`` (``0 <= i < n``) draws from ``fold_in(key(seed), i)``; chunk ``k`` holds the samples
``order[k c : (k + 1) c]`` (``c`` = ``chunk``; ``order`` is the ids, or the ids sorted by the
``group_by`` estimate). A chunk is one call of a compiled program: ``jax.vmap`` of
sample -> :func:`flexmb.simulate` -> output function, under ``jax.shard_map`` over the devices
(each device solves its slice in its own adaptive loop and stops when its slowest member is
done). The last chunk is padded to the same size, so the program compiles once.

With ``jax.process_count() > 1`` (after ``jax.distributed.initialize``), process ``p`` of ``P``
runs the chunks ``k = p (mod P)`` on its local devices, writes its own chunk files, manifest and
log into the shared ``path``, and after a barrier process 0 writes the summary.
"""

from __future__ import annotations

import hashlib
import inspect
import json
import logging
import time
import warnings
from pathlib import Path
from typing import Callable

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental import multihost_utils
from jax.sharding import Mesh, NamedSharding, PartitionSpec
from tqdm.auto import tqdm

from .._simulate import simulate
from ..model import Model
from ..scene import SceneError
from . import _store
from ._results import (INVALID_DRAW, NONFINITE_OUTPUT, OK, SOLVE_FAILED, Results, assemble)
from ._sample import Sampler

logger = logging.getLogger("flexmb.montecarlo")
#: simulate() options a Monte Carlo run passes through (the others it sets itself)
SIMULATE_OPTIONS = ("solver", "rtol", "atol", "dt0", "adaptive", "dtmin", "max_steps", "audit", "projection")
#: samples per call when evaluating a ``group_by`` estimate
ESTIMATE_BLOCK = 4096


def _integer(v, name, minimum):
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < minimum:
        raise SceneError(f"montecarlo: argument '{name}' must be an integer >= {minimum}, got {v!r}")
    return int(v)


def _barrier(name: str):
    if jax.process_count() > 1:
        multihost_utils.sync_global_devices(name)


def sample_key(seed, i):
    """The PRNG key of sample ``i``: ``fold_in(key(seed), i)`` (``seed`` a uint32 array)."""
    return jax.random.fold_in(jax.random.key(seed), i)


class _Program:
    """The compiled chunk program and the run's static layout. The seed is an argument, so a
    new seed reuses the program (:func:`_program` caches them per model, functions and
    options)."""

    def __init__(self, model, sample, outputs, t1, t0, ts, controls, options, devices, vectorize):
        self.sampler = Sampler(model, sample)
        self.outputs, self.controls, self.options = outputs, controls, options
        self.t0, self.t1, self.ts = t0, t1, ts
        self.devices = list(devices)
        self.vectorize = vectorize
        self.meta = {}
        layout = jax.eval_shape(self._one, jnp.zeros((), jnp.uint32), jnp.zeros((), jnp.uint32))
        self.layout = layout
        self.param_bounds = self.sampler.bounds
        self.traj_reasons = self.meta["reasons"]
        self.output_names = tuple(layout["outputs"])
        self.reasons = (self.traj_reasons
                        + tuple(f"parameter '{p}' drawn outside its physical set ({lo}, {hi})" for p, lo, hi in self.param_bounds)
                        + tuple(f"output '{k}' is NaN or inf" for k in self.output_names))
        nd = len(self.devices)
        if vectorize == "all":
            batched = lambda seed, ids, valid: jax.vmap(self._one, (None, 0))(seed, ids)  # noqa: E731
        elif vectorize == 1:  # one solve after another; a padded entry is skipped, not solved
            def batched(seed, ids, valid):
                return jax.lax.map(lambda a: jax.lax.cond(a[1], lambda i: self._one(seed, i), self._blank, a[0]),
                                   (ids, valid))
        else:  # groups of `vectorize` samples vmapped, the groups one after another
            batched = lambda seed, ids, valid: jax.lax.map(lambda i: self._one(seed, i), ids,  # noqa: E731
                                                           batch_size=vectorize)
        if nd > 1:
            mesh = Mesh(np.array(self.devices), ("sample",))
            self.sharding = NamedSharding(mesh, PartitionSpec("sample"))
            spec = PartitionSpec("sample")
            fn = jax.shard_map(batched, mesh=mesh, in_specs=(PartitionSpec(), spec, spec), out_specs=spec,
                               check_vma=False)
        else:
            self.sharding = None
            fn = batched
        self.fn = jax.jit(fn)
        self._draws = jax.jit(jax.vmap(self._draw_inputs, (None, 0)))

    def _blank(self, i):
        return jax.tree.map(lambda a: jnp.zeros(a.shape, a.dtype), self.layout)

    def _one(self, seed, i):
        model, state, args, inputs, bad = self.sampler(sample_key(seed, i))
        traj = simulate(model, state, self.t1, t0=self.t0, ts=self.ts, controls=self.controls, args=args,
                        throw=False, **self.options)
        self.meta["reasons"] = tuple(traj.reasons) or ("",)
        out = self.outputs(traj)
        if not isinstance(out, dict) or not out or not all(isinstance(k, str) for k in out):
            raise SceneError("montecarlo: the output function must return a non-empty dict {name: array} "
                             f"of a Trajectory, got {type(out).__name__}")
        out = {k: jnp.asarray(out[k]) for k in sorted(out)}  # pytree order (the reasons table's)
        for k, v in out.items():
            if not jnp.issubdtype(v.dtype, jnp.number) and v.dtype != jnp.bool_:
                raise SceneError(f"montecarlo: output '{k}' must be numeric, got dtype {v.dtype}")
        finite = jnp.stack([jnp.all(jnp.isfinite(v)) if jnp.issubdtype(v.dtype, jnp.inexact) else jnp.array(True)
                            for v in out.values()])
        n_base = len(self.meta["reasons"])
        n_params = bad.shape[0]
        invalid = jnp.any(bad)
        status = jnp.where(invalid, INVALID_DRAW,
                           jnp.where(traj.status != 0, SOLVE_FAILED, jnp.where(jnp.all(finite), OK, NONFINITE_OUTPUT)))
        reason = jnp.select([status == INVALID_DRAW, status == SOLVE_FAILED, status == NONFINITE_OUTPUT],
                            [n_base + jnp.argmax(bad) if n_params else 0, traj.reason,
                             n_base + n_params + jnp.argmin(finite)], 0)
        failed_at = jnp.asarray(traj.failed_at)
        return {"status": status.astype(jnp.int32), "reason": reason.astype(jnp.int32),
                "failed_at": jnp.where(invalid, jnp.nan, failed_at),  # nothing was solved
                "num_steps": jnp.asarray(traj.num_steps).astype(jnp.int32), "inputs": inputs, "outputs": out}

    def _draw_inputs(self, seed, i):
        return self.sampler(sample_key(seed, i))[3]

    def draws(self, seed: int, ids) -> dict:
        """The recorded inputs of samples ``ids`` (no simulation)."""
        return jax.device_get(self._draws(np.uint32(seed), jnp.asarray(ids, jnp.uint32)))

    def __call__(self, seed: int, ids: np.ndarray, size: int) -> dict:
        """The results of samples ``ids``, padded to ``size`` rounded up to a multiple of the
        device count (so that every chunk calls one compiled program)."""
        n, nd = len(ids), len(self.devices)
        width = -(-max(size, n) // nd) * nd
        padded = np.concatenate([ids, np.full(width - n, ids[-1], ids.dtype)]).astype(np.uint32)
        valid = np.arange(width) < n
        put = (lambda a: jax.device_put(a, self.sharding)) if self.sharding is not None else \
            (lambda a: jax.device_put(a, self.devices[0]))
        res = jax.device_get(self.fn(np.uint32(seed), put(padded), put(valid)))
        return jax.tree.map(lambda a: np.asarray(a)[:n], res)


#: compiled chunk programs by model, functions and options (most recent last)
_PROGRAMS: dict = {}
PROGRAM_CACHE_SIZE = 8


def _program(model, sample, outputs, t1, t0, ts, controls, options, devices, vectorize) -> _Program:
    """A :class:`_Program`, reused when the same model (its structure and array values), sampler,
    output and controls functions, horizon, saved times, options, devices and vectorization come
    again (a resumed run, another seed or sample count, a second run in a notebook)."""
    structure = hashlib.sha256(str(jax.tree.structure(model)).encode()).hexdigest()
    key = (structure, _fingerprint(model), sample, outputs, controls, float(t0), float(t1), np.asarray(ts).tobytes(),
           json.dumps(_plain_options(options), sort_keys=True), tuple(d.id for d in devices),
           tuple(d.platform for d in devices), vectorize)
    if key in _PROGRAMS:
        _PROGRAMS[key] = _PROGRAMS.pop(key)
        return _PROGRAMS[key]
    prog = _Program(model, sample, outputs, t1, t0, ts, controls, options, devices, vectorize)
    _PROGRAMS[key] = prog
    while len(_PROGRAMS) > PROGRAM_CACHE_SIZE:
        _PROGRAMS.pop(next(iter(_PROGRAMS)))
    return prog


def _estimate_order(sample, group_by, n, seed) -> np.ndarray:
    f = jax.jit(jax.vmap(lambda s, i: jnp.asarray(group_by(sample(sample_key(s, i))), float), (None, 0)))
    est = []
    for start in range(0, n, ESTIMATE_BLOCK):
        ids = np.arange(start, min(n, start + ESTIMATE_BLOCK), dtype=np.uint32)
        pad = np.concatenate([ids, np.full(ESTIMATE_BLOCK - len(ids), ids[-1], np.uint32)]) if n > ESTIMATE_BLOCK else ids
        e = np.asarray(f(np.uint32(seed), pad))[:len(ids)]
        if e.shape != (len(ids),):
            raise SceneError(f"montecarlo: group_by must return one scalar per sample, got shape {e.shape[1:]}")
        est.append(e)
    est = np.concatenate(est)
    est = np.where(np.isfinite(est), est, np.inf)
    return np.argsort(est, kind="stable").astype(np.int64)


def _fingerprint(model: Model) -> str:
    """A hash of the model's arrays (a resumed run must simulate the same model)."""
    h = hashlib.sha256()
    for leaf in jax.tree.leaves(model):
        if isinstance(leaf, (jax.Array, np.ndarray)):
            a = np.ascontiguousarray(np.asarray(leaf))
            h.update(str((a.shape, a.dtype)).encode())
            h.update(a.tobytes())
    return h.hexdigest()[:16]


def _plain_options(options: dict) -> dict:
    out = {}
    for k, v in options.items():
        if isinstance(v, diffrax.AbstractSolver):
            v = type(v).__name__
        elif v is not None and not isinstance(v, (bool, int, float, str)):
            v = float(v)
        out[k] = v
    return out


def run(model: Model, sample: Callable, outputs: Callable, t1: float, *, n: int, path=None, chunk: int = 64,
        seed: int = 0, t0: float = 0.0, ts=None, n_save: int = 101, controls=None, devices=None,
        group_by: Callable | None = None, vectorize: int | str = "auto", kinematics: bool = True,
        progress: bool = True, log: bool = True, on_chunk: Callable | None = None, **simulate_options) -> Results:
    """Run ``n`` dispersed rollouts of ``model`` from ``t0`` to ``t1`` and return their outputs.

    Args:
        sample: ``sample(key) -> Sample``: the initial state, dispersed parameters, controls
            ``args`` and other draws of one PRNG key (:class:`flexmb.montecarlo.Sample`).
        outputs: ``outputs(trajectory) -> {name: array}``: what to keep of each rollout (peak tip
            deflection, settling time, largest reaction...), computed inside the batch.
        n: number of samples (ids ``0 .. n-1``); seed: the run's seed.
        path: a folder to write the run to (chunk files, manifest, log, summary); a rerun with
            the same folder resumes, skipping finished chunks. None keeps results in memory.
        chunk: samples per chunk (per program call); the chunk layout depends on ``n``,
            ``chunk`` and ``group_by`` only, not on the device count.
        ts, n_save: saved times (default ``n_save`` evenly spaced); controls: as in simulate.
        devices: devices to shard each chunk over (default: this process's local devices).
        group_by: ``group_by(sample) -> scalar``, a cheap estimate of a sample's step count
            (e.g. its highest modal frequency): samples are run in its order, so each chunk
            holds samples of similar cost (docs/montecarlo.md §5).
        vectorize: samples solved together in one vmapped adaptive loop on a device (each
            group runs until its slowest member is done); a device's groups run one after
            another. ``"all"``: the device's whole share of the chunk in one vmap (for GPUs);
            ``1``: each sample in its own loop; ``"auto"`` (default): 1 on CPU devices, where a
            vmapped step costs as much per sample as a single one (docs/montecarlo.md §5),
            ``"all"`` on accelerators.
        kinematics: let the trajectory carry poses, points, accelerations and reactions at
            the saved times (``simulate(outputs=...)``); False when the outputs need only ``q``
            and ``u`` (cheaper).
        progress: a progress bar over the samples with samples/s and ETA; log: a line per
            chunk to the ``flexmb.montecarlo`` logger (and to ``log.txt`` in ``path``).
        on_chunk: ``on_chunk(info)`` after each chunk is on disk (``info``: the manifest line).
        **simulate_options: passed to :func:`flexmb.simulate` (``solver``, ``rtol``, ``atol``,
            ``dt0``, ``adaptive``, ``dtmin``, ``max_steps``, ``audit``, ``projection``);
            defaults ``rtol = atol = 1e-6``, ``max_steps = 16384``, ``audit = False``.

    A failed sample (invalid draw, failed solve, NaN or inf outputs) is kept with its status and
    reason; it never stops the batch or enters the statistics.
    """
    if not isinstance(model, Model):
        raise SceneError(f"montecarlo: 'model' must be a compiled flexmb.Model, got {type(model).__name__}")
    if not callable(outputs):
        raise SceneError(f"montecarlo: 'outputs' must be a function Trajectory -> dict, got {outputs!r}")
    if group_by is not None and not callable(group_by):
        raise SceneError(f"montecarlo: 'group_by' must be a function Sample -> scalar, got {group_by!r}")
    if on_chunk is not None and not callable(on_chunk):
        raise SceneError(f"montecarlo: 'on_chunk' must be a function info -> None, got {on_chunk!r}")
    n = _integer(n, "n", 1)
    chunk = _integer(chunk, "chunk", 1)
    seed = _integer(seed, "seed", 0)
    if n > 2**32 or seed >= 2**32:   # sample ids and seeds are uint32 in the keys
        raise SceneError(f"montecarlo: 'n' must be at most 2**32 and 'seed' below 2**32, got n={n}, seed={seed}")
    for name, v in (("t0", t0), ("t1", t1)):
        if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) or not np.isfinite(v):
            raise SceneError(f"montecarlo: argument '{name}' must be a finite number, got {v!r}")
    unknown = sorted(set(simulate_options) - set(SIMULATE_OPTIONS))
    if unknown:
        allowed = [p for p in inspect.signature(simulate).parameters if p in SIMULATE_OPTIONS]
        raise SceneError(f"montecarlo: unknown simulate options {unknown} (allowed: {allowed})")
    options = {"rtol": 1e-6, "atol": 1e-6, "max_steps": 16384, "audit": False, **simulate_options,
               "outputs": bool(kinematics)}
    if ts is None:
        n_save = _integer(n_save, "n_save", 2)
        ts = np.linspace(float(t0), float(t1), n_save)
    ts = np.asarray(ts, float)
    devices = list(jax.local_devices() if devices is None else devices)
    if not devices:
        raise SceneError("montecarlo: no devices given")
    process, n_proc = jax.process_index(), jax.process_count()
    if n_proc > 1 and path is None:
        raise SceneError("montecarlo: a multi-process run needs 'path' (a folder every process can reach): "
                         "the processes meet only through its files")
    foreign = [d for d in devices if d.process_index != process]
    if foreign:
        raise SceneError(f"montecarlo: devices {foreign} belong to other processes (give this process's local devices)")

    if vectorize == "auto":
        vectorize = 1 if all(d.platform == "cpu" for d in devices) else "all"
    elif vectorize != "all":
        if isinstance(vectorize, str):
            raise SceneError(f"montecarlo: argument 'vectorize' must be 'auto', 'all' or an integer >= 1, got {vectorize!r}")
        vectorize = _integer(vectorize, "vectorize", 1)
    program = _program(model, sample, outputs, t1, t0, ts, controls, options, devices, vectorize)
    n_chunks = -(-n // chunk)
    spec = {"format": _store.FORMAT, "n": n, "chunk": chunk, "seed": seed, "n_chunks": n_chunks,
            "t0": float(t0), "t1": float(t1), "ts": ts.tolist(),
            "order": "id" if group_by is None else "group_by",
            "inputs": {k: list(v.shape) for k, v in program.layout["inputs"].items()},
            "outputs": {k: list(v.shape) for k, v in program.layout["outputs"].items()},
            "simulate": _plain_options(options), "model": _fingerprint(model),
            "reasons": list(program.reasons), "parameters": [list(b) for b in program.param_bounds]}

    order = None
    if path is not None:
        path = Path(path)
        if (path / "run.json").exists():  # every process checks an existing run (a mismatch raises in all)
            _store.open_run(path, spec, process, write=False)
        if process == 0:
            _store.open_run(path, spec, process)
        if group_by is not None:
            # read before the barrier: no process writes order.npy until every process is past
            # it, so all of them see the same folder and take the same branch below
            order = _store.load_order(path)
        _barrier("flexmb.montecarlo:open")
        if process != 0:
            _store.open_run(path, spec, process, write=False)
        if order is not None and order.shape != (n,):
            raise SceneError(f"montecarlo: '{path}/order.npy' has {order.shape} ids, not {n}")
    if group_by is not None and order is None:
        order = _estimate_order(sample, group_by, n, seed)
        if path is not None and process == 0:
            _store.save_order(path, order)
        _barrier("flexmb.montecarlo:order")
    ids_all = np.arange(n, dtype=np.int64) if order is None else order

    mine = [k for k in range(n_chunks) if k % n_proc == process]
    done = set()
    if path is not None:
        done = _verified_chunks(path, n_chunks, ids_all, chunk, mine, process)
        if done:
            _check_sampler(program, seed, path, min(done), spec)
    todo = [k for k in mine if k not in done]
    n_todo = sum(len(ids_all[k * chunk:(k + 1) * chunk]) for k in todo)
    n_mine = sum(len(ids_all[k * chunk:(k + 1) * chunk]) for k in mine)
    if log and done:
        _log(path, f"resuming: {len([k for k in mine if k in done])} of this process's {len(mine)} chunks are on disk",
             process, log)
    bar = tqdm(total=n_mine, initial=n_mine - n_todo, unit="sample", disable=not progress,
               desc=f"montecarlo{'' if n_proc == 1 else f' p{process}'}")
    parts = []
    failed_total = 0
    try:
        for k in todo:
            ids = ids_all[k * chunk:(k + 1) * chunk]
            t_start = time.perf_counter()
            res = program(seed, ids, chunk)
            seconds = time.perf_counter() - t_start
            arrays = {"ids": ids.astype(np.int64), "status": res["status"], "reason": res["reason"],
                      "failed_at": res["failed_at"], "num_steps": res["num_steps"]}
            arrays.update({f"in.{name}": np.asarray(v) for name, v in res["inputs"].items()})
            arrays.update({f"out.{name}": np.asarray(v) for name, v in res["outputs"].items()})
            failed = int(np.sum(res["status"] != OK))
            failed_total += failed
            info = {"chunk": k, "n_chunks": n_chunks, "samples": int(len(ids)), "first_id": int(ids.min()),
                    "last_id": int(ids.max()), "failed": failed, "seconds": round(seconds, 4),
                    "samples_per_s": round(len(ids) / seconds, 3), "steps_min": int(res["num_steps"].min()),
                    "steps_max": int(res["num_steps"].max()), "steps_mean": float(res["num_steps"].mean()),
                    "process": process, "devices": len(devices), "time": time.time()}
            if path is not None:
                _store.write_chunk(path, k, arrays, process)
                _store.append_line(path, "manifest.jsonl", json.dumps(info), process)
            else:
                parts.append(arrays)
            _log(path, f"chunk {k + 1}/{n_chunks}: {len(ids)} samples (ids {info['first_id']}-{info['last_id']}), "
                       f"{failed} failed, {seconds:.3g} s ({info['samples_per_s']:.4g} samples/s), "
                       f"steps {info['steps_min']}-{info['steps_max']}", process, log)
            bar.update(len(ids))
            bar.set_postfix_str(f"{failed_total} failed")
            if on_chunk is not None:
                on_chunk(info)
    finally:
        bar.close()
    if path is None:
        return assemble(parts, spec)
    _barrier("flexmb.montecarlo:done")
    results = assemble([_store.read_chunk(path, k) for k in sorted(_store.finished_chunks(path, n_chunks))], spec, path,
                       tuple(k for k in range(n_chunks) if k not in _store.finished_chunks(path, n_chunks)))
    if process == 0 and not results.missing:
        _store.write_atomic(path / "summary.json", lambda f: f.write(json.dumps(results.to_json(), indent=1).encode()))
    return results


def _verified_chunks(path: Path, n_chunks: int, ids_all, chunk: int, mine, process: int) -> set:
    """The chunks on disk, each checked: a file that cannot be read is set aside (renamed
    ``.bad``) to be run again; one holding other ids than the run's chunk is refused; a chunk of
    this process's share with no manifest line (a kill between the file and its line) gets one
    marked ``recovered``."""
    listed = {int(r["chunk"]) for r in _store.read_manifest(path) if "chunk" in r}
    done = set()
    for k in sorted(_store.finished_chunks(path, n_chunks)):
        f = _store.chunk_file(path, k)
        try:
            with np.load(f) as z:
                ids = z["ids"]
        except Exception as exc:  # noqa: BLE001 - damaged on disk: run it again
            if k in mine:
                f.replace(f.with_suffix(".bad"))
                warnings.warn(f"montecarlo: chunk file '{f}' cannot be read ({exc}); set aside as .bad, "
                              "the chunk runs again", RuntimeWarning, stacklevel=3)
            continue
        want = ids_all[k * chunk:(k + 1) * chunk]
        if not np.array_equal(ids, want):
            raise SceneError(f"montecarlo: chunk file '{f}' holds samples {ids[:4].tolist()}..., not this run's "
                             f"{want[:4].tolist()}...: the folder mixes runs (give another path)")
        done.add(k)
        if k in mine and k not in listed:
            _store.append_line(path, "manifest.jsonl", json.dumps({"chunk": k, "samples": int(len(ids)), "recovered": True,
                                                                  "process": process, "time": time.time()}), process)
    return done


#: samples whose draws a resumed run compares with the ones on disk
CHECKED_DRAWS = 3


def _check_sampler(program: _Program, seed: int, path: Path, k: int, spec: dict):
    """Refuse to resume with a sampler that draws differently: the first samples of chunk
    ``k`` are drawn again and their recorded inputs compared (to 1e-12: the same draw through
    another compiled program may round differently). A changed output or controls function is
    not detected."""
    stored = _store.read_chunk(path, k)
    ids = stored["ids"][:CHECKED_DRAWS]
    fresh = program.draws(seed, ids)
    for name in spec["inputs"]:
        a, b = np.asarray(stored[f"in.{name}"][:CHECKED_DRAWS], float), np.asarray(fresh[name], float)
        if a.shape != b.shape or not np.allclose(a, b, rtol=1e-12, atol=1e-300, equal_nan=True):
            raise SceneError(f"montecarlo: '{path}' was run with another sampler: sample {int(ids[0])}'s input "
                             f"'{name}' is {a.ravel()[:3]} on disk, {b.ravel()[:3]} now (give another path)")


def _log(path, line: str, process: int, enabled: bool):
    if not enabled:
        return
    logger.info(line)
    if path is not None:
        _store.append_line(path, "log.txt", time.strftime("%Y-%m-%d %H:%M:%S ") + line, process)

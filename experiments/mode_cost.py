"""Cost of a flexible body against its number of modal coordinates (issue 23, item 7: no
performance cliffs): a beam clamped on a free hub (``fm.Revolute`` about z) with ``m`` bending
modes, ``m = 1..32`` (its free block, the one the elimination inverts, has ``m + 1`` rows, its
body blocks ``m + 6``). Per ``m``:

* ``eval_s``: the cost of one vector-field evaluation inside :func:`flexmb.simulate`, from
  fixed-step Tsit5 runs (``adaptive=False``, ``dt0=--dt``, ``outputs=False``, ``audit=False``;
  6 evaluations a step, FSAL) of ``steps`` and ``steps // 4`` steps of the same compiled
  program (warm; ``steps`` makes the long run last about ``--target`` s, 40 to 5000): the
  difference of the two times over the difference of their evaluations, so that the fixed cost
  of a call (Python, the first evaluation, the failure probes) drops out;
* ``fd_s``: a warm jitted forward-dynamics call (``jax.jit`` of ``fm.forward_dynamics(...).udot``
  with the run-time checks off, the model's default ``one_kernel=False``), and ``fd_batch_s``
  per state of a jitted ``jax.vmap`` of it over ``--batch`` states;
* ``fd_compile_s`` (trace, lower and compile of that call) and ``sim_compile_s`` (the first
  :func:`flexmb.simulate` call less a warm one).

Times are the least over ``--rounds`` interleaved rounds. ``--before`` also measures the small
linear algebra as it was before this study (``flexmb/core/_linalg.py`` of commit
``--before-rev``: LAPACK's Cholesky from 10 rows on, a ``dot`` above 4096 multiply-adds): per
``m`` a child process runs this script on a copy of the package holding that file, then this
process measures the current one (load drift between the two is what separates them).
``max_ratio``: the largest ratio between neighbouring ``m`` of each curve.

The block kernels alone (``kernels``): the inverse of the ``(m + 1)``-row block (the unrolled
closed form, the symmetric sweep in a loop, LAPACK's Cholesky), the body's largest product
``(m + 6)^2 (m + 1)`` (one multiply-reduce, a sum of multiply-reduces over pieces of 8 columns,
``jnp.matmul``) and its second moments ``klij,k,l->ij`` (one reduce over both summed axes, or
one axis at a time), written out here as ``flexmb/core/_linalg.py`` has them, each per call in
a ``fori_loop`` (one XLA:CPU kernel where it holds no LAPACK call or large ``dot``) and per
matrix in a jitted ``vmap`` over 256.

    python experiments/mode_cost.py --before      # full run, before and after
    python experiments/mode_cost.py --quick       # smoke run (m = 1..4, 9..11)

Writes ``experiments/results/mode_cost.json`` and ``mode_cost.png``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common as common  # noqa: E402

common.float64()
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import flexmb as fm  # noqa: E402

fm.cpu_defaults()  # flexmb's XLA:CPU settings, before the first JAX computation

#: the last commit of flexmb/core/_linalg.py before this study (issue 23, item 7)
BEFORE_REV = "60ba46d672ac1d0158e7b55e534ca9a25d91b10b"
LINALG = "flexmb/core/_linalg.py"
#: the fewest and most steps of a timed simulate run (``max_steps``: one compile for all)
MIN_STEPS, MAX_STEPS = 40, 5000


def beam_model(m: int):
    beam = fm.Beam("beam", 2.0, E=7e10, rho=2700, A=4e-4, Iy=1.33e-8, Iz=1.33e-8, bending_y=m,
                   bending_z=0, axial=0, points={"tip": 2.0})
    with warnings.catch_warnings():  # (more than 24 shapes: a PhysicsWarning, wanted here)
        warnings.simplefilter("ignore", fm.PhysicsWarning)
        return fm.compile_scene(fm.Scene([beam], [fm.Revolute("hub", None, "beam", (0, 0, 1))]))


# ---------------------------------------------------------------------------------------------
# the dynamics: simulate, forward dynamics, compile
# ---------------------------------------------------------------------------------------------
class Timed:
    """One ``m``: the compiled forward dynamics (single and batched) and the simulate calls."""

    def __init__(self, m, args):
        model = self.model = beam_model(m)
        self.dt = args.dt
        self.state = fm.State(jnp.zeros(model.nq), jnp.zeros(model.nv).at[0].set(1.0))
        rng = np.random.default_rng(0)
        self.qs = jnp.asarray(0.01 * rng.normal(size=(args.batch, model.nq)))
        self.us = jnp.asarray(rng.normal(size=(args.batch, model.nv)))
        with fm.runtime_checks(False):
            f = jax.jit(lambda q, u: fm.forward_dynamics(model, fm.State(q, u)).udot)
            self.fd, t = common.compile_timed(f, self.state.q, self.state.u)
            self.fdb = jax.jit(jax.vmap(lambda q, u: fm.forward_dynamics(model, fm.State(q, u)).udot))
            jax.block_until_ready(self.fdb(self.qs, self.us))
        self.fd_compile_s = t["compile_s"]
        t0 = time.perf_counter()
        self.sim(MIN_STEPS)
        first = time.perf_counter() - t0
        t0 = time.perf_counter()
        self.sim(MIN_STEPS)
        warm = time.perf_counter() - t0
        self.sim_compile_s = first - warm
        # as many steps as make the long run last about --target s (the warm call overestimates
        # an evaluation: it holds the call's fixed cost)
        self.steps = int(np.clip(args.target / warm * MIN_STEPS, MIN_STEPS, MAX_STEPS))

    def sim(self, n):
        tr = fm.simulate(self.model, self.state, n * self.dt, dt0=self.dt, adaptive=False,
                         n_save=2, outputs=False, audit=False, max_steps=MAX_STEPS + 16)
        return jax.block_until_ready(tr.u)


def measure(m, args) -> dict:
    """The row of ``m`` under the flexmb this process imported."""
    v = Timed(m, args)
    steps = v.steps
    short = max(1, steps // 4)
    calls = [lambda: v.sim(steps), lambda: v.sim(short),
             common.blocking(v.fd, v.state.q, v.state.u), common.blocking(v.fdb, v.qs, v.us)]
    t_long, t_short, t_fd, t_fdb = common.interleaved(calls, args.rounds, 1)
    fd = common.time_calls(calls[2], 3, min_time=0.05)["best_s"]
    return {"modes": m, "block_rows": m + 1, "body_rows": m + 6,
            "eval_s": (t_long - t_short) / (6 * (steps - short)),
            "eval_total_s": t_long / (6 * steps + 1),
            "sim_s": t_long, "sim_short_s": t_short, "steps": steps, "short_steps": short,
            "fd_s": min(t_fd, fd), "fd_batch_s": t_fdb / args.batch, "batch": args.batch,
            "fd_compile_s": v.fd_compile_s, "sim_compile_s": v.sim_compile_s,
            "finite": bool(np.all(np.isfinite(np.asarray(v.sim(steps))))),
            "load": os.getloadavg()[0]}


def before_package(rev: str, where: Path) -> Path:
    """A copy of the ``flexmb`` package in ``where`` with ``flexmb/core/_linalg.py`` of ``rev``."""
    shutil.copytree(common.ROOT / "flexmb", where / "flexmb",
                    ignore=shutil.ignore_patterns("__pycache__"))
    old = subprocess.run(["git", "show", f"{rev}:{LINALG}"], cwd=common.ROOT, capture_output=True,
                         text=True, check=True).stdout
    (where / LINALG).write_text(old)
    return where


def _sha1(path) -> str:
    return hashlib.sha1(Path(path).read_bytes()).hexdigest()


def measure_before(m, args, package: Path) -> dict:
    """The row of ``m`` measured by a child process on the old package."""
    with tempfile.TemporaryDirectory() as out:
        env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(package), os.environ.get("PYTHONPATH", "")]))
        cmd = [sys.executable, __file__, "--child", "--modes", str(m), "--rounds", str(args.rounds),
               "--target", str(args.target), "--dt", str(args.dt), "--batch", str(args.batch),
               "--out", out]
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True)
        if proc.returncode:
            raise RuntimeError(proc.stderr[-3000:])
        child = json.loads((Path(out) / "mode_cost_child.json").read_text())
    assert child["linalg_sha1"] == _sha1(package / LINALG), "the child did not import the old package"
    return child["rows"][0]


# ---------------------------------------------------------------------------------------------
# the block kernels alone (as flexmb/core/_linalg.py writes them)
# ---------------------------------------------------------------------------------------------
def _tr(a):
    return jnp.swapaxes(a, -1, -2)


def multiply_reduce(a, b):
    return jnp.sum(a[..., :, None, :] * _tr(b)[..., None, :, :], axis=-1)


def pieces(a, b, c=8):
    """``mm`` above 4096 multiply-adds: multiply-reduce over ``c`` columns of ``a`` at a time."""
    out = multiply_reduce(a[..., :c], b[..., :c, :])
    for j in range(c, a.shape[-1], c):
        out = out + multiply_reduce(a[..., j:j + c], b[..., j:j + c, :])
    return out


def closed_form(A):
    """Adjugates up to 3x3, Schur complements on a leading block of at most 3 rows above."""
    n = A.shape[-1]
    if n == 1:
        return 1.0 / A
    if n == 2:
        a, b, c, d = A[..., 0, 0], A[..., 0, 1], A[..., 1, 0], A[..., 1, 1]
        return jnp.stack([jnp.stack([d, -b], -1), jnp.stack([-c, a], -1)], -2) / (a * d - b * c)[..., None, None]
    if n == 3:
        c0, c1, c2 = A[..., :, 0], A[..., :, 1], A[..., :, 2]
        r = jnp.stack([jnp.cross(c1, c2), jnp.cross(c2, c0), jnp.cross(c0, c1)], -2)
        return r / jnp.sum(c0 * r[..., 0, :], -1)[..., None, None]
    mm = lambda a, b: multiply_reduce(a, b) if a.shape[-2] * a.shape[-1] * b.shape[-1] <= 4096 else pieces(a, b)  # noqa: E731
    k = min(3, n // 2)
    a, b, d = A[..., :k, :k], A[..., :k, k:], A[..., k:, k:]
    ai = closed_form(a)
    aib = mm(ai, b)
    si = closed_form(d - mm(_tr(b), aib))
    top_right = -mm(aib, si)
    top_left = ai - mm(top_right, _tr(aib))
    return jnp.concatenate([jnp.concatenate([top_left, top_right], -1),
                            jnp.concatenate([_tr(top_right), si], -1)], -2)


def sweep(A):
    """The symmetric sweep, one pivot a step of a ``fori_loop``; gives ``-A^{-1}`` (negated)."""
    io = jnp.arange(A.shape[-1])

    def step(k, A):
        e = io == k
        c = jax.lax.dynamic_index_in_dim(A, k, -1, keepdims=False)
        d = jax.lax.dynamic_index_in_dim(c, k, -1, keepdims=True)
        g = c / d
        h = jnp.where(e, -1.0 / d, g)
        rest = A - c[..., :, None] * g[..., None, :]
        return jnp.where(e[:, None], h[..., None, :], jnp.where(e[None, :], h[..., :, None], rest))

    return -jax.lax.fori_loop(0, A.shape[-1], step, A)


def cholesky(A):
    eye = jnp.broadcast_to(jnp.eye(A.shape[-1], dtype=A.dtype), A.shape)
    return jax.scipy.linalg.cho_solve(jax.scipy.linalg.cho_factor(A), eye)


def contract_one_reduce(B, d, e):
    """``klij,k,l->ij`` (a body's second moments, ``m`` modes) as one product and one reduce
    over both summed axes (``contract`` before)."""
    return jnp.sum(jnp.transpose(B, (2, 3, 0, 1)) * d[:, None] * e, (-2, -1))


def contract_pairwise(B, d, e):
    """The same as ``contract`` has it now: ``sum_l (sum_k B_klij d_k) e_l``."""
    return jnp.sum(jnp.sum(jnp.transpose(B, (2, 3, 1, 0)) * d, -1) * e, -1)


def _in_loop(f, iters):
    """``f`` evaluated ``iters`` times in a ``fori_loop`` on inputs that change each trip (so
    nothing is hoisted): the loop of a simulation in small."""
    def run(x, *rest):
        def body(i, acc):
            return acc + f(x + (i * 1e-3) * jnp.eye(x.shape[-2], x.shape[-1], dtype=x.dtype), *rest)
        return jax.lax.fori_loop(0, iters, body, jnp.zeros_like(f(x, *rest)))
    return jax.jit(run)


def kernel_row(m, rounds, batch=256, iters=100) -> dict:
    n, w = m + 1, m + 6
    rng = np.random.default_rng(m)
    a = rng.normal(size=(batch, 1, n, n))
    A = jnp.asarray(a @ np.swapaxes(a, -1, -2) + n * np.eye(n))
    P = jnp.asarray(rng.normal(size=(batch, 1, w, w)))
    Q = jnp.asarray(rng.normal(size=(batch, 1, w, n)))
    B = jnp.asarray(rng.normal(size=(batch, m, m, 3, 3)))
    d, e = jnp.asarray(rng.normal(size=(batch, m))), jnp.asarray(rng.normal(size=(batch, m)))
    kernels = [("inverse", "closed_form", closed_form, (A,)), ("inverse", "sweep", sweep, (A,)),
               ("inverse", "cholesky", cholesky, (A,)),
               ("product", "multiply_reduce", multiply_reduce, (P, Q)),
               ("product", "pieces", pieces, (P, Q)), ("product", "matmul", jnp.matmul, (P, Q)),
               ("contract", "one_reduce", contract_one_reduce, (B, d, e)),
               ("contract", "pairwise", contract_pairwise, (B, d, e))]
    calls = []
    for _, _, f, args in kernels:
        loop, vm = _in_loop(f, iters), jax.jit(jax.vmap(f))
        one = tuple(x[0] for x in args)
        jax.block_until_ready((loop(*one), vm(*args)))
        calls += [common.blocking(loop, *one), common.blocking(vm, *args)]
    best = common.interleaved(calls, rounds, 3)
    row = {"modes": m, "block_rows": n, "body_rows": w, "product_macs": w * w * n}
    for i, (kind, name, _, _) in enumerate(kernels):
        row[f"{kind}_{name}_loop_s"] = best[2 * i] / iters
        row[f"{kind}_{name}_batch_s"] = best[2 * i + 1] / batch
    return row


# ---------------------------------------------------------------------------------------------
def max_ratio(rows, key):
    """The largest ratio between neighbouring ``m`` (either way) and where it is."""
    best = (1.0, None)
    for a, b in zip(rows, rows[1:]):
        if b["modes"] != a["modes"] + 1:
            continue
        r = max(b[key] / a[key], a[key] / b[key])
        if r > best[0]:
            best = (r, [a["modes"], b["modes"]])
    return {"ratio": best[0], "between": best[1]}


def main() -> None:
    p = common.parser(__doc__)
    p.add_argument("--modes", type=int, nargs="*", default=None, help="mode counts (default 1..32)")
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--target", type=float, default=0.2, help="seconds of the long simulate run")
    p.add_argument("--dt", type=float, default=1e-5, help="fixed step (stable up to 32 modes)")
    p.add_argument("--batch", type=int, default=64, help="states of the vmapped forward dynamics")
    p.add_argument("--before", action="store_true", help="also the old _linalg.py (child processes)")
    p.add_argument("--before-rev", default=BEFORE_REV, help="commit of the old _linalg.py")
    p.add_argument("--no-kernels", action="store_true", help="skip the block kernels alone")
    p.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.modes is None:
        args.modes = [1, 2, 3, 4, 9, 10, 11] if args.quick else list(range(1, 33))
    if args.quick:
        args.rounds, args.target, args.batch = 2, 0.02, 8
    if args.child:  # one measurement under the flexmb on PYTHONPATH
        rows = [measure(m, args) for m in args.modes]
        common.write_json(args.out / "mode_cost_child.json",
                          {"rows": rows, "linalg_sha1": _sha1(Path(fm.__file__).parent / "core" / "_linalg.py")})
        return
    t_start = time.perf_counter()
    here = Path(fm.__file__).resolve().parent
    if here != common.ROOT / "flexmb":  # (an editable install pointing elsewhere)
        print(f"warning: flexmb imported from {here}, not from this checkout; set PYTHONPATH", flush=True)
    doc = {"config": common.config(args), "machine": common.machine_info(),
           "linalg_sha1": {"after": _sha1(here / "core" / "_linalg.py"),
                           "flexmb_from_checkout": here == common.ROOT / "flexmb"},
           "scene": "Beam('beam', 2.0, E=7e10, rho=2700, A=4e-4, Iy=Iz=1.33e-8, bending_y=m, "
                    "bending_z=0, axial=0) on a free Revolute hub about z; free block m + 1 rows, "
                    "body blocks m + 6",
           "timing": "least of interleaved rounds; eval_s = (t(steps) - t(steps//4)) / (6 * "
                     "(steps - steps//4)), Tsit5 fixed step, steps per m for a long run of about "
                     "--target s; before: a child process per m on "
                     f"{LINALG} of --before-rev",
           "kernels": [], "rows": ({"before": []} if args.before else {}) | {"after": []}}
    if not args.no_kernels:
        for m in args.modes:
            k = kernel_row(m, args.rounds)
            doc["kernels"].append(k)
            print(f"m={m:2d} kernels, us in a loop / batched: " + ", ".join(
                f"{key[:-7]} {k[key] * 1e6:.2f} / {k[key[:-7] + '_batch_s'] * 1e6:.2f}"
                for key in k if key.endswith("_loop_s")), flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        package = before_package(args.before_rev, Path(tmp)) if args.before else None
        if package is not None:
            doc["linalg_sha1"]["before"] = _sha1(package / LINALG)
        for m in args.modes:
            rows = {}
            if package is not None:
                rows["before"] = measure_before(m, args, package)
            rows["after"] = measure(m, args)
            for name, r in rows.items():
                doc["rows"][name].append(r)
            print(f"m={m:2d} " + "  ".join(
                f"{n}: eval {r['eval_s'] * 1e6:7.1f} us, fd {r['fd_s'] * 1e6:6.0f} us, batched "
                f"{r['fd_batch_s'] * 1e6:6.1f} us/state, compile fd {r['fd_compile_s']:.1f} s sim "
                f"{r['sim_compile_s']:.1f} s (load {r['load']:.1f})" for n, r in rows.items()), flush=True)
    doc["max_ratio"] = {n: {k: max_ratio(rows, k) for k in ("eval_s", "fd_s", "fd_batch_s")}
                        for n, rows in doc["rows"].items()}
    jpath, ppath = args.out / "mode_cost.json", args.out / "mode_cost.png"

    def draw():
        fig, ax = common.figure(1, 6, (31, 4.2))
        for name, rows in doc["rows"].items():
            x = [r["modes"] for r in rows]
            st = "o-" if name == "after" else "s--"
            mr = doc["max_ratio"][name]
            ax[0].semilogy(x, [r["eval_s"] * 1e6 for r in rows], st,
                           label=f"{name} (largest neighbour ratio {mr['eval_s']['ratio']:.2f})")
            ax[1].semilogy(x, [r["fd_s"] * 1e6 for r in rows], st, label=f"{name}: single call")
            ax[1].semilogy(x, [r["fd_batch_s"] * 1e6 for r in rows], st, alpha=0.6,
                           label=f"{name}: per state of a vmapped batch")
            ax[2].plot(x, [r["sim_compile_s"] for r in rows], st, label=f"{name}: simulate")
            ax[2].plot(x, [r["fd_compile_s"] for r in rows], st, alpha=0.6, label=f"{name}: forward dynamics")
        ax[0].set_ylabel("us / vector-field evaluation in simulate")
        ax[1].set_ylabel("us / jitted forward dynamics")
        ax[2].set_ylabel("compile s")
        ks = doc["kernels"]
        if ks:
            x = [k["modes"] for k in ks]
            for j, kind in ((3, "inverse"), (4, "product"), (5, "contract")):
                names = [key[len(kind) + 1:-7] for key in ks[0] if key.startswith(kind) and key.endswith("_loop_s")]
                for c, name in enumerate(names):
                    ax[j].semilogy(x, [k[f"{kind}_{name}_loop_s"] * 1e6 for k in ks], "o-", color=f"C{c}",
                                   label=f"{name}, in a loop")
                    ax[j].semilogy(x, [k[f"{kind}_{name}_batch_s"] * 1e6 for k in ks], "s:", color=f"C{c}",
                                   label=f"{name}, batched (per matrix)")
            ax[3].set_ylabel("us / inverse of the (m+1)-row block")
            ax[4].set_ylabel("us / product (m+6)^2 (m+1) multiply-adds")
            ax[5].set_ylabel("us / contract klij,k,l->ij (B: m x m x 3 x 3)")
        for a in ax:
            a.set_xlabel("modes m of the hub beam")
        m = doc["machine"]
        ax[0].set_title(f"{m['cpu_model']}, {m['cpu_count']} CPUs, load {m['loadavg_start'][0]:.1f}", fontsize=8)
        common.save_figure(fig, ppath, legend_fontsize=7)

    def summary(d):
        names = list(d["rows"])
        head = "".join(f"{n + ' eval us':>16}{n + ' fd us':>13}{n + ' batch us':>16}{n + ' sim comp s':>18}" for n in names)
        lines = ["  m" + head]
        for i, m in enumerate(r["modes"] for r in d["rows"][names[0]]):
            lines.append(f"{m:3d}" + "".join(
                f"{d['rows'][n][i]['eval_s'] * 1e6:16.1f}{d['rows'][n][i]['fd_s'] * 1e6:13.0f}"
                f"{d['rows'][n][i]['fd_batch_s'] * 1e6:16.1f}{d['rows'][n][i]['sim_compile_s']:18.1f}"
                for n in names))
        for n in names:
            r = d["max_ratio"][n]
            lines.append(f"{n}: largest neighbour ratio: eval {r['eval_s']['ratio']:.2f} at m = "
                         f"{r['eval_s']['between']}, fd {r['fd_s']['ratio']:.2f} at m = {r['fd_s']['between']}, "
                         f"batched {r['fd_batch_s']['ratio']:.2f} at m = {r['fd_batch_s']['between']}")
        return "\n".join(lines)

    common.finish(doc, t_start, lambda: common.write_json(jpath, doc), draw, summary, (jpath, ppath))


if __name__ == "__main__":
    main()

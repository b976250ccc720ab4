"""The results of a Monte Carlo run: per-sample arrays, statistics over the samples that
succeeded, failures in words, sensitivities and plots (docs/montecarlo.md §4).

Statistics never include a failed sample: a sample whose draw was invalid, whose solve failed or
whose outputs are NaN or inf is counted and listed (:meth:`Results.failures`) instead.

Sensitivity of an output to a sampled input is Spearman's rank correlation over the successful
samples (Pearson's on request): ``rho = corr(rank(x), rank(y))``, with the two-sided 95 %
significance bound ``1.96 / sqrt(n - 1)`` of an independent pair beside it. Rank correlation
measures a monotonic influence whatever the scale of either quantity; it does not separate
inputs that were drawn correlated, and it misses an influence that is not monotonic.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

from ..scene import SceneError
from . import _store

#: sample status codes
OK, INVALID_DRAW, SOLVE_FAILED, NONFINITE_OUTPUT = 0, 1, 2, 3
STATUS = {OK: "ok", INVALID_DRAW: "invalid draw", SOLVE_FAILED: "solve failed", NONFINITE_OUTPUT: "non-finite output"}
#: the percentiles a summary reports
PERCENTILES = (1.0, 5.0, 50.0, 95.0, 99.0)


@dataclasses.dataclass(frozen=True, eq=False)
class Results:
    """Per-sample results (one row per sample, sorted by sample id).

    Attributes:
        ids: sample ids ``[n]``; status: :data:`STATUS` codes ``[n]``; reason: index into
            ``reasons`` (0: none) ``[n]``; failed_at: time a failed solve reached ``[n]``;
            num_steps: solver steps ``[n]``.
        inputs: ``{name: [n, ...]}`` the recorded draws (dispersed parameters by name, scalar
            ``args`` leaves as ``args.<path>``, the sampler's ``record``).
        outputs: ``{name: [n, ...]}`` the output function's values.
        reasons: failure reasons in words; path: the run folder (or None);
        missing: chunks not (yet) on disk.
    """

    ids: np.ndarray
    status: np.ndarray
    reason: np.ndarray
    failed_at: np.ndarray
    num_steps: np.ndarray
    inputs: dict
    outputs: dict
    reasons: tuple = ()
    path: Path | None = None
    missing: tuple = ()

    @property
    def n(self) -> int:
        return int(self.ids.shape[0])

    @property
    def ok(self) -> np.ndarray:
        """``[n]`` True where the sample succeeded."""
        return self.status == OK

    @property
    def n_failed(self) -> int:
        return int(np.sum(~self.ok))

    def failures(self) -> list:
        """``[{"id", "status", "reason", "failed_at"}]`` of every failed sample."""
        out = []
        for i in np.flatnonzero(~self.ok):
            r = int(self.reason[i])
            out.append({"id": int(self.ids[i]), "status": STATUS.get(int(self.status[i]), str(self.status[i])),
                        "reason": self.reasons[r] if 0 <= r < len(self.reasons) else f"reason {r}",
                        "failed_at": float(self.failed_at[i])})
        return out

    def _output(self, name):
        if name not in self.outputs:
            raise SceneError(f"montecarlo: unknown output '{name}' (outputs: {sorted(self.outputs)})")
        return self.outputs[name]

    def summary(self, percentiles=PERCENTILES) -> dict:
        """``{output: {"n", "n_failed", "mean", "std", "min", "max", "min_id", "max_id",
        "percentiles": {p: value}}}`` over the successful samples (elementwise for an output
        that is an array per sample; ``std`` with ``ddof = 1``)."""
        ok = self.ok
        out = {}
        for name, v in self.outputs.items():
            x = np.asarray(v)[ok].astype(float)   # counts and flags too (a bool's mean is a fraction)
            s = {"n": int(ok.sum()), "n_failed": self.n_failed}
            if x.shape[0] == 0:
                s.update(mean=None, std=None, min=None, max=None, min_id=None, max_id=None,
                         percentiles={float(p): None for p in percentiles})
            else:
                ids = self.ids[ok]
                s.update(mean=_plain(x.mean(0)), std=_plain(x.std(0, ddof=1) if x.shape[0] > 1 else np.zeros(x.shape[1:])),
                         min=_plain(x.min(0)), max=_plain(x.max(0)),
                         min_id=_plain(ids[np.argmin(x, 0)]), max_id=_plain(ids[np.argmax(x, 0)]),
                         percentiles={float(p): _plain(np.percentile(x, p, axis=0)) for p in percentiles})
            out[name] = s
        return out

    def sensitivity(self, outputs=None, method: str = "spearman") -> dict:
        """``{output: {input: rho}}``: the correlation of each scalar output with each scalar
        input over the successful samples (module docstring); ``"bound"`` holds the 95 %
        bound of an unrelated pair."""
        if method not in ("spearman", "pearson"):
            raise SceneError(f"montecarlo: sensitivity method must be 'spearman' or 'pearson', got {method!r}")
        names = [k for k, v in self.outputs.items() if np.ndim(v) == 1] if outputs is None else list(outputs)
        ok = self.ok
        ins = {k: np.asarray(v, float)[ok] for k, v in self.inputs.items() if np.ndim(v) == 1}
        res = {}
        for name in names:
            y = np.asarray(self._output(name), float)
            if y.ndim != 1:
                raise SceneError(f"montecarlo: output '{name}' is not a scalar per sample (shape {y.shape[1:]})")
            y = y[ok]
            row = {k: _corr(x, y, method) for k, x in ins.items()}
            row["bound"] = 1.96 / np.sqrt(max(len(y) - 1, 1))
            res[name] = row
        return res

    def report(self, percentiles=(5.0, 50.0, 95.0)) -> str:
        """A table of the scalar outputs' statistics, the failures and the strongest
        sensitivities."""
        lines = [f"{self.n} samples, {self.n_failed} failed" + (f", {len(self.missing)} chunks missing" if self.missing else "")]
        summ = self.summary(percentiles)
        head = f"{'output':>20} {'mean':>11} {'std':>10} " + " ".join(f"{'p' + format(p, 'g'):>10}" for p in percentiles) \
            + f" {'max':>10} {'(id)':>7}"
        lines.append(head)
        for name, s in summ.items():
            if np.ndim(s["mean"]) or s["mean"] is None:
                continue
            lines.append(f"{name:>20} {s['mean']:11.4g} {s['std']:10.3g} "
                         + " ".join(f"{s['percentiles'][float(p)]:10.4g}" for p in percentiles)
                         + f" {s['max']:10.4g} {s['max_id']:7d}")
        by_reason = {}
        for f in self.failures():
            by_reason.setdefault(f"{f['status']}: {f['reason']}", []).append(f["id"])
        for why, ids in by_reason.items():
            lines.append(f"failed ({len(ids)}): {why}; ids {ids[:8]}{' ...' if len(ids) > 8 else ''}")
        if self.ok.sum() > 2 and self.inputs:
            for name, row in self.sensitivity().items():
                bound = row.pop("bound")
                top = sorted(((abs(r), k, r) for k, r in row.items() if np.isfinite(r)), reverse=True)[:3]
                if top:
                    lines.append(f"{name}: " + ", ".join(f"{k} {r:+.2f}" for _, k, r in top)
                                 + f" (Spearman; |rho| < {bound:.2f} is noise)")
        return "\n".join(lines)

    def plot(self, output: str, ax=None, bins: int = 40, percentiles=(5.0, 50.0, 95.0), label=None):
        """Histogram of a scalar output over the successful samples, with its percentiles
        marked and the empirical distribution function on a second axis; returns the axis."""
        import matplotlib.pyplot as plt  # optional dependency (the 'plot' helper only)
        x = np.asarray(self._output(output), float)
        if x.ndim != 1:
            raise SceneError(f"montecarlo: plot needs a scalar output; '{output}' has shape {x.shape[1:]} per sample")
        x = x[self.ok]
        if ax is None:
            _, ax = plt.subplots(figsize=(5, 3.2))
        ax.hist(x, bins=bins, color="tab:blue", alpha=0.6)
        for p in percentiles:
            v = np.percentile(x, p)
            ax.axvline(v, color="k", lw=0.8, ls="--")
            ax.annotate(f"p{p:g}", (v, 1), xycoords=("data", "axes fraction"), ha="center", va="bottom", fontsize=7)
        ax.set_xlabel(label or output)
        ax.set_ylabel("samples")
        cdf = ax.twinx()
        xs = np.sort(x)
        cdf.step(xs, np.arange(1, len(xs) + 1) / max(len(xs), 1), where="post", color="tab:red", lw=1)
        cdf.set_ylim(0, 1.02)
        cdf.set_ylabel("fraction below", color="tab:red")
        ax.set_title(f"{output}: {len(x)} samples" + (f", {self.n_failed} failed" if self.n_failed else ""), fontsize=9)
        return ax

    def to_json(self) -> dict:
        """The summary, failures and sensitivities as plain JSON values."""
        return {"n": self.n, "n_failed": self.n_failed, "missing_chunks": list(self.missing),
                "summary": self.summary(), "failures": self.failures()[:1000],
                "sensitivity": _finite_or_none(self.sensitivity()) if self.ok.sum() > 2 and self.inputs else {}}


def _finite_or_none(tree):
    """NaN and inf as None (strict JSON): a correlation with a constant input is undefined."""
    if isinstance(tree, dict):
        return {k: _finite_or_none(v) for k, v in tree.items()}
    return tree if np.isfinite(tree) else None


def _plain(v):
    v = np.asarray(v)
    return v.item() if v.ndim == 0 else v.tolist()


def _rank(x):
    order = np.argsort(x, kind="stable")
    r = np.empty(len(x), float)
    r[order] = np.arange(len(x))
    # ties share their mean rank
    xs = x[order]
    i = 0
    while i < len(xs):
        j = i
        while j + 1 < len(xs) and xs[j + 1] == xs[i]:
            j += 1
        if j > i:
            r[order[i:j + 1]] = (i + j) / 2
        i = j + 1
    return r


def _corr(x, y, method):
    if len(x) < 3:
        return float("nan")
    if method == "spearman":
        x, y = _rank(x), _rank(y)
    sx, sy = x.std(), y.std()
    if sx == 0 or sy == 0:
        return float("nan")
    return float(np.mean((x - x.mean()) * (y - y.mean())) / (sx * sy))


def load(path) -> Results:
    """The results of the run in folder ``path`` (every chunk on disk; ``missing`` lists the
    chunks not there yet)."""
    path = Path(path)
    meta = path / "run.json"
    if not meta.exists():
        raise SceneError(f"montecarlo: '{path}' is not a run folder (no run.json)")
    spec = json.loads(meta.read_text())
    n_chunks = int(spec["n_chunks"])
    done = sorted(_store.finished_chunks(path, n_chunks))
    parts = [_store.read_chunk(path, k) for k in done]
    return assemble(parts, spec, path, tuple(k for k in range(n_chunks) if k not in set(done)))


def assemble(parts: list, spec: dict, path=None, missing=()) -> Results:
    """:class:`Results` from chunk arrays (sorted by sample id)."""
    ins = list(spec["inputs"])
    outs = list(spec["outputs"])
    if not parts:
        empty = lambda shape, dt=float: np.zeros((0,) + tuple(shape), dt)  # noqa: E731
        return Results(np.zeros(0, np.int64), np.zeros(0, np.int32), np.zeros(0, np.int32), empty(()), np.zeros(0, np.int64),
                       {k: empty(spec["inputs"][k]) for k in ins}, {k: empty(spec["outputs"][k]) for k in outs},
                       tuple(spec["reasons"]), path, tuple(missing))
    cat = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    order = np.argsort(cat["ids"], kind="stable")
    cat = {k: v[order] for k, v in cat.items()}
    return Results(cat["ids"], cat["status"], cat["reason"], cat["failed_at"], cat["num_steps"],
                   {k: cat[f"in.{k}"] for k in ins}, {k: cat[f"out.{k}"] for k in outs},
                   tuple(spec["reasons"]), path, tuple(missing))

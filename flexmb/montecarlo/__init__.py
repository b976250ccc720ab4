"""Monte Carlo: thousands of dispersed rollouts, vmapped in chunks, sharded over devices,
written to disk chunk by chunk, resumable, and shared between the processes of a
``jax.distributed`` job; statistics, failures and sensitivities of their outputs
(docs/montecarlo.md).

    import flexmb.identify as fid
    import flexmb.montecarlo as mc

    def sample(key):
        k1, k2 = jax.random.split(key)
        return mc.Sample(state0, parameters={fid.frequency("beam", 0): 0.82 * (1 + 0.05 * jax.random.normal(k1))},
                         args={"torque": 2.0 * (1 + 0.1 * jax.random.normal(k2)), "duration": 4.0})

    def outputs(traj):
        return {"peak_tip": jnp.max(jnp.abs(tip_deflection(traj)))}

    res = mc.run(model, sample, outputs, t1=20.0, n=10_000, path="runs/slew", controls=slew_torque)
    print(res.report())

Layout: :mod:`._sample` (what a sampler returns and how it becomes a model), :mod:`._run`
(chunks, devices, processes, progress), :mod:`._store` (the run folder), :mod:`._results`
(statistics, failures, sensitivities, plots).
"""

from ._sample import Sample
from ._results import (INVALID_DRAW, NONFINITE_OUTPUT, OK, PERCENTILES, SOLVE_FAILED, STATUS, Results, load)
from ._run import SIMULATE_OPTIONS, run

__all__ = ["Sample", "run", "load", "Results", "STATUS", "OK", "INVALID_DRAW", "SOLVE_FAILED", "NONFINITE_OUTPUT",
           "PERCENTILES", "SIMULATE_OPTIONS"]

"""A small Monte Carlo job for tests/test_montecarlo.py, importable (the scene, sampler and
outputs) and runnable as a subprocess (to force several host devices, to be killed mid-way,
or to be one process of a two-process ``jax.distributed`` job on the loopback address).

The scene is a torsional oscillator: a body of polar inertia ``I`` on a hinge about ``z`` with a
spring ``k``: ``theta(t) = theta0 cos(w t) + (rate0 / w) sin(w t)``, ``w = sqrt(k / I)``.

    python tests/mc_job.py --path DIR --n 22 --chunk 4 [--devices 4] [--sleep 0.5]
                           [--process 0 --processes 2 --port 12345] [--cache DIR] [--out FILE.npz]
"""

import argparse
import os
import sys

INERTIA = 2.0     # kg m^2 about the hinge
STIFFNESS = 4.0   # N m / rad (w0 = sqrt(2) rad/s)
T1 = 3.0


def build():
    import jax.numpy as jnp
    import numpy as np

    import flexmb as fm

    scene = fm.Scene([fm.Body("bob", 1.0, inertia=np.diag([1.0, 1.0, INERTIA]))],
                     [fm.Revolute("hinge", None, "bob", (0.0, 0.0, 1.0), stiffness=STIFFNESS)], fm.NoGravity())
    return fm.compile_scene(scene), jnp


def sampler(spread=0.2):
    import jax
    import jax.numpy as jnp

    import flexmb as fm
    import flexmb.identify as fid
    import flexmb.montecarlo as mc

    def sample(key):
        k1, k2, k3 = jax.random.split(key, 3)
        theta0 = 0.3 * jax.random.normal(k1)
        rate0 = 0.2 * jax.random.normal(k2)
        k = STIFFNESS * jnp.exp(spread * jax.random.normal(k3))
        return mc.Sample(fm.State(theta0[None], rate0[None]), parameters={fid.joint_stiffness("hinge", "angle"): k},
                         record={"theta0": theta0, "rate0": rate0, "amplitude": jnp.hypot(theta0, rate0 / jnp.sqrt(k / INERTIA))})
    return sample


def outputs(traj):
    import jax.numpy as jnp
    theta = traj.coordinate("hinge", "angle")
    return {"theta_end": theta[-1], "peak": jnp.max(jnp.abs(theta)), "history": theta, "positive_end": theta[-1] > 0}


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--path", required=True)
    ap.add_argument("--n", type=int, default=22)
    ap.add_argument("--chunk", type=int, default=4)
    ap.add_argument("--devices", type=int, default=1)
    ap.add_argument("--sleep", type=float, default=0.0)
    ap.add_argument("--process", type=int, default=None)
    ap.add_argument("--processes", type=int, default=1)
    ap.add_argument("--port", type=int, default=0)
    ap.add_argument("--cache", default=None)
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    if a.devices > 1:
        os.environ["XLA_FLAGS"] = os.environ.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={a.devices}"
    import jax
    jax.config.update("jax_enable_x64", True)
    jax.config.update("jax_platforms", "cpu")
    if a.process is not None:
        jax.distributed.initialize(f"127.0.0.1:{a.port}", num_processes=a.processes, process_id=a.process)
    import time

    import numpy as np

    import flexmb as fm
    import flexmb.montecarlo as mc
    if a.cache:
        fm.compile_cache(a.cache)
    model, _ = build()
    on_chunk = (lambda info: time.sleep(a.sleep)) if a.sleep else None
    res = mc.run(model, sampler(), outputs, T1, n=a.n, chunk=a.chunk, path=a.path, n_save=16, progress=False,
                 on_chunk=on_chunk, rtol=1e-9, atol=1e-9)
    if a.out:
        np.savez(a.out, ids=res.ids, status=res.status, **{f"in.{k}": v for k, v in res.inputs.items()},
                 **{f"out.{k}": v for k, v in res.outputs.items()})
    print(f"process {jax.process_index()}: {res.n} samples, {res.n_failed} failed, {len(jax.local_devices())} devices",
          flush=True)
    if a.process is not None:
        jax.distributed.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""One MPM simulation over several devices: the shared cube problem
(``benchmarks/taichi/taichi_problem.py``, float32, 64^3 box) over 1, 2, 4 and 8 devices,
with its particles split and the grid whole on each (``jaxmpm.mpm.over_devices``; dense
and block-sparse grids), or with the box cut into one slab per device along x
(``jaxmpm.mpm.over_slabs``, the slabs' widths balanced by particle count), on dense and
block-sparse grids.

    python benchmarks/bench_parallel.py --n 100000 --devices 1 2 4 8 --block 0 4 \
        --decomposition particles slabs

On a machine with one CPU the devices are forced (``--xla_force_host_platform_device_count``,
set here before JAX starts): they share the same cores, so the figures show the overhead
of the sums over devices (an all-reduce of every transfer; for slabs, the exchange of
the shared node layers and the migration), not a speed-up. On a machine
with several GPUs the same command measures the strong scaling. One JSON line per device
count and decomposition: the median time of one step (a compiled loop of 20 steps), the
particle slots over all devices (a slab decomposition gives each device room for 1.25 times
the most particles that one slab holds; on forced devices, which share the cores, the
slots' total and the boxes' nodes set the time), and the largest
difference of the positions against the one-device run.

``--grazing SPACING`` times instead the grazing impact's MPM phase at zone entry
(``grazing-mars`` at that patch spacing, float32, the default physics and grid) over 1 and
the given numbers of slabs (``--set slabs=N``: a compiled chunk of ``--steps`` coupled
steps; the slabs sized by the patch, ``slab_headroom`` 2), with the same JSON lines.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import sys
import time


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=100_000)
    ap.add_argument("--devices", type=int, nargs="+", default=[1, 2, 4, 8])
    ap.add_argument("--block", type=int, nargs="+", default=[0, 4])
    ap.add_argument(
        "--decomposition", nargs="+", default=["particles", "slabs"], choices=["particles", "slabs"]
    )
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--grazing", type=float, default=None, metavar="SPACING")
    args = ap.parse_args()
    # host devices for a CPU-only machine (the flag does nothing to GPUs)
    flag = f"--xla_force_host_platform_device_count={max(args.devices)}"
    os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {flag}".strip()
    import equinox as eqx
    import jax
    import numpy as np

    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    import bench_mpm

    import jaxmpm

    if args.grazing:
        return grazing(args)
    bc = bench_mpm.load_problem(bench_mpm.DEFAULT_REF)
    n = args.n - args.n % math.lcm(*args.devices)  # a multiple of every device count
    cases = [(how, block) for how in args.decomposition for block in args.block]
    for how, block in cases:
        model, state = bench_mpm.build(bc, n, True, True, block=block)

        def run(m, s):
            return jaxmpm.repeated(lambda c: jaxmpm.mpm.step(m, c), args.steps)(s)

        ref = None
        for k in args.devices:
            devices = jax.devices()[:k]
            if how == "slabs":  # room for 1.25 times the most particles a slab holds
                g = model.grid
                cell = np.floor((np.asarray(state.particles.x[:, 0]) - g.origin[0]) / g.dx)
                cell = cell.clip(0, g.cells[0] - 1).astype(int)
                edges = np.asarray(jaxmpm.mpm.balanced_edges(g.cells[0], k, cell))
                most = np.bincount(np.searchsorted(edges[1:-1], cell, side="right")).max()
                cap = min(n, int(1.25 * most))
                slots = k * cap
                f = eqx.filter_jit(
                    lambda m, s, d=devices, c=cap, e=tuple(edges): jaxmpm.mpm.over_slabs(
                        m, s, args.steps, d, c, edges=e
                    )
                )
            else:
                f = eqx.filter_jit(lambda m, s, d=devices: jaxmpm.mpm.over_devices(run, m, s, d))
                slots = n
            out = jax.block_until_ready(f(model, state))
            times = []
            for _ in range(args.repeats):
                t = time.perf_counter()
                jax.block_until_ready(f(model, state))
                times.append(time.perf_counter() - t)
            x = np.asarray(out.particles.x)
            ref = x if ref is None else ref
            rec = {
                "n": n,
                "decomposition": how,
                "block": block,
                "devices": k,
                "particle_slots": slots,
                "platform": devices[0].platform,
                "ms_per_step": round(1e3 * statistics.median(times) / args.steps, 3),
                "max_dx_vs_first_m": float(np.max(np.abs(x - ref))),
            }
            print(json.dumps(rec), flush=True)


def grazing(args):
    import dataclasses

    import equinox as eqx
    import jax

    jax.config.update("jax_enable_x64", True)  # the approach; the MPM runs in float32
    import numpy as np

    import jaxmpm
    import jaxmpm.scenarios as S
    from jaxmpm.simulate import ReverseMode, mpm_phase

    setup = S.get("grazing-mars").build(spacing=args.grazing, dtype="float32")
    start = eqx.filter_jit(jaxmpm.impact.initial)(setup.params, setup.cfg)
    mode = ReverseMode(rule=jaxmpm.mpm.Autodiff())
    ref = None
    for k in [0] + [d for d in args.devices if d > 1]:
        d = dataclasses.replace(setup.cfg.discretisation, slabs=k)
        cfg = dataclasses.replace(setup.cfg, discretisation=d)
        f = jax.jit(lambda c, cfg=cfg: mpm_phase(cfg, c, mode, steps=args.steps))
        out, rows = jax.block_until_ready(f(start.coupled))
        times = []
        for _ in range(args.repeats):
            t = time.perf_counter()
            jax.block_until_ready(f(start.coupled))
            times.append(time.perf_counter() - t)
        x = np.asarray(out.state.particles.x)
        ref = x if ref is None else ref
        rec = {
            "grazing_spacing_m": args.grazing,
            "n": int(x.shape[0]),
            "block": cfg.discretisation.block,
            "slabs": k,
            "platform": jax.devices()[0].platform,
            "ms_per_step": round(1e3 * statistics.median(times) / args.steps, 3),
            "max_dx_vs_first_m": float(np.max(np.abs(x - ref))),
            "free_at_end": int(np.sum(np.asarray(out.phase) == jaxmpm.impact.FREE)),
        }
        print(json.dumps(rec), flush=True)


if __name__ == "__main__":
    sys.exit(main())

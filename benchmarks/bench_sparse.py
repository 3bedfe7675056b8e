"""The grazing impact's coupled MPM step on the dense grid against the block-sparse one.

    python benchmarks/bench_sparse.py --spacing 36e3 25e3 15e3 --block 4 8 [--sorted]

For each spacing, the ``grazing-mars`` scenario at zone entry (float32, the default
physics), once with the dense box and once per block size: the rows of the nodal arrays,
the median wall time of one coupled step (from a compiled loop of 10 steps, after a
warm-up; the grids are timed in turn within each repeat, and the speed-up is the median,
with its quartiles, of the repeats' ratios), the temporary memory XLA allocates for that
loop (its ``memory_analysis``), and the largest difference of the particle positions after
those steps against the dense grid's (zero where the two sum the same numbers in the same
order).  ``--sorted`` also times each block-sparse grid with the particles sorted by block
(``jaxmpm.mpm.block_order``, what ``--set sort_particles=true`` does at the start of every
chunk; ``blockB_sorted``).  One JSON line per spacing.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time


def one(spacing: float, blocks, reps: int, sort: bool = False) -> dict:
    import jax

    jax.config.update("jax_enable_x64", True)  # the approach; the MPM runs in float32
    import equinox as eqx
    import numpy as np

    import jaxmpm
    import jaxmpm.scenarios as S
    from jaxmpm.loops import repeated

    steps = 10
    rec = {"spacing_m": spacing}
    runs = {}
    for block in (0, *blocks):
        setup = S.get("grazing-mars").build(spacing=spacing, dtype="float32", grid_block=block)
        cfg = setup.cfg
        start = eqx.filter_jit(jaxmpm.impact.initial)(setup.params, cfg)
        model = jaxmpm.impact.model_for(cfg)
        run = jax.jit(repeated(lambda c, m=model: jaxmpm.impact.coupled_step(m, c), steps))
        out = jax.block_until_ready(run(start.coupled))
        mem = run.lower(start.coupled).compile().memory_analysis()
        name = "dense" if block == 0 else f"block{block}"
        runs[name] = (run, start.coupled)
        if block and sort:
            order = jaxmpm.mpm.block_order(model.grid, start.coupled.state.particles.x)
            c = start.coupled
            parts = jax.tree.map(lambda a: a[order], c.state.particles)
            c = jaxmpm.impact.Coupled(
                type(c.state)(parts, c.state.time, c.state.step), c.phase[order]
            )
            runs[f"{name}_sorted"] = (run, c)
        rec["particles"] = int(start.coupled.state.particles.x.shape[0])
        rec[f"{name}_rows"] = model.grid.num_nodes
        if mem is not None:
            rec[f"{name}_temp_MB"] = round(mem.temp_size_in_bytes / 2**20, 1)
        x = np.asarray(out.state.particles.x)
        if block == 0:
            ref = x
        else:
            rec[f"{name}_max_dx_m"] = float(np.max(np.abs(x - ref)))
    # the grids in turn within each repeat, so that the machine's drift falls on all alike
    times = {name: [] for name in runs}
    for _ in range(reps):
        for name, (run, c) in runs.items():
            t = time.perf_counter()
            jax.block_until_ready(run(c))
            times[name].append(time.perf_counter() - t)
    for name, ts in times.items():
        rec[f"{name}_step_ms"] = round(1e3 * statistics.median(ts) / steps, 2)
        if name != "dense":
            ratios = [d / b for d, b in zip(times["dense"], ts)]
            rec[f"{name}_speedup"] = round(statistics.median(ratios), 3)
            rec[f"{name}_speedup_quartiles"] = [
                round(q, 3) for q in statistics.quantiles(ratios, n=4)[::2]
            ]
    return rec


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--spacing", type=float, nargs="+", default=[36e3, 25e3, 15e3])
    ap.add_argument("--block", type=int, nargs="+", default=[4])
    ap.add_argument("--reps", type=int, default=20)
    ap.add_argument("--sorted", action="store_true", help="also the particles sorted by block")
    args = ap.parse_args()
    for spacing in args.spacing:
        print(json.dumps(one(spacing, args.block, args.reps, args.sorted)), flush=True)


if __name__ == "__main__":
    sys.exit(main())

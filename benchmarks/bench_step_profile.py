"""Where the grazing impact's MPM step spends its time on the dense grid, and how many nodes
a block-sparse grid would hold.

    python benchmarks/bench_step_profile.py --spacing 36e3 25e3 15e3

For each spacing, the ``grazing-mars`` scenario at zone entry (float32, the default
physics): the median wall time of one coupled step (a 10-step compiled loop), and of its
pieces run on their own with the same shapes: the stencil, the first scatter (7 channels),
a gather (6 channels), the constitutive update, the nodal update (body force, boundaries,
division by the mass) and the remap's division. The pieces that scale with the grid's node
count, not with the particles, are the nodal update and the remap, plus the zeroing of each
scatter's target. Then the nodes the particles' stencils touch, and the nodes of the blocks
of 4^3 and 8^3 nodes that contain them (what a block-sparse grid would allocate at the
start of the impact). One JSON line per spacing.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time


def one(spacing: float, reps: int) -> dict:
    import jax

    jax.config.update("jax_enable_x64", True)  # the approach; the MPM runs in float32
    import equinox as eqx
    import jax.numpy as jnp
    import numpy as np

    import jaxmpm
    import jaxmpm.scenarios as S
    from jaxmpm.loops import repeated
    from jaxmpm.mpm import _kernels as k
    from jaxmpm.mpm._shape import stencil
    from jaxmpm.mpm._transfer import g2p, p2g

    setup = S.get("grazing-mars").build(spacing=spacing, dtype="float32")
    cfg = setup.cfg
    start = jax.block_until_ready(eqx.filter_jit(jaxmpm.impact.initial)(setup.params, cfg))
    model = jaxmpm.impact.model_for(cfg)
    g, c = model.grid, start.coupled
    p = c.state.particles
    x, n = p.x, p.x.shape[0]

    def median_ms(f, *args, per=1):
        f = jax.jit(f)
        jax.block_until_ready(f(*args))
        times = []
        for _ in range(reps):
            t = time.perf_counter()
            jax.block_until_ready(f(*args))
            times.append(time.perf_counter() - t)
        return round(1e3 * statistics.median(times) / per, 3)

    steps = 10
    s = stencil(g, x)
    nodes = g.node_positions(x.dtype).reshape(-1, g.dim)
    m = jnp.ones(g.num_nodes, x.dtype)
    mom = jnp.ones((g.num_nodes, g.dim), x.dtype)
    L = jnp.full((n, 3, 3), 1e-4, x.dtype)
    rec = {
        "spacing_m": spacing,
        "particles": n,
        "grid_cells": list(g.cells),
        "grid_nodes": g.num_nodes,
        "physics": cfg.physics,
        "coupled_step_ms": median_ms(
            repeated(lambda c: jaxmpm.impact.coupled_step(model, c), steps), c, per=steps
        ),
        "stencil_ms": median_ms(lambda x: stencil(g, x), x),
        "scatter_7_ms": median_ms(
            lambda s, v: p2g(g, s, v), s, jnp.ones(s.index.shape + (7,), x.dtype)
        ),
        "gather_6_ms": median_ms(g2p, s, jnp.ones((g.num_nodes, 6), x.dtype)),
        "constitutive_ms": median_ms(
            lambda L, S, V, E, D: k.material_step(model, p.material, L, S, V, p.mass, E, D),
            L,
            p.stress,
            p.volume,
            p.energy,
            p.damage,
        ),
        "nodal_update_ms": median_ms(
            lambda y, m, mom: k.grid_update(model, y, m, mom, mom), nodes, m, mom
        ),
        "remap_division_ms": median_ms(
            lambda y, m, mom: k.nodal_velocity(model, y, mom, m), nodes, m, mom
        ),
    }
    idx = np.asarray(s.index).reshape(-1)
    ijk = np.stack(np.unravel_index(idx, g.shape), -1)
    rec["touched_nodes"] = int(np.unique(idx).size)
    for b in (4, 8):
        lattice = tuple(-(-np.asarray(g.shape) // b))
        blocks = np.unique(np.ravel_multi_index(tuple((ijk // b).T), lattice)).size
        rec[f"block{b}_nodes"] = int(blocks * b**3)
    return rec


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--spacing", type=float, nargs="+", default=[36e3, 25e3, 15e3])
    ap.add_argument("--reps", type=int, default=20)
    args = ap.parse_args()
    for spacing in args.spacing:
        print(json.dumps(one(spacing, args.reps)), flush=True)


if __name__ == "__main__":
    sys.exit(main())

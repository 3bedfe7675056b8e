"""Throughput and derivative cost of the 3D MUSL step, side by side with Taichi.

The problem is the Taichi reference's (``benchmarks/taichi/taichi_problem.py``): an elastic
cube, 8 particles per cell, in a 64^3 grid, float32, gravity, 3 wall layers that zero the
normal velocity component (``slip``, which is what the reference's ``bc_v`` does).

    python benchmarks/bench_mpm.py --n 10000 100000 --steps 100 --repeats 5
    python benchmarks/bench_mpm.py --n 100000 --grad          # reverse + forward mode
    python benchmarks/bench_mpm.py --n 10000 --taichi         # also run the Taichi reference
    python benchmarks/bench_mpm.py --n 10000 --crosscheck ti.npz   # compare final positions
    python benchmarks/bench_mpm.py --n 10000 100000 --block 0 4   # dense and block-sparse

Prints one JSON line per measurement; ``benchmarks/RESULTS.md`` records them with the
machine and the command.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
DEFAULT_REF = os.path.join(HERE, "taichi")


def load_problem(ref_dir):
    sys.path.insert(0, os.path.abspath(ref_dir))
    import taichi_problem

    return taichi_problem


def hydrodynamic(bc, dtype):
    """The problem's material as the hydrodynamic model: Tillotson form with ``A = B = K``
    of the elastic constants and basalt's other parameters, the same shear modulus,
    Drucker-Prager strength, melting and the default artificial viscosity (every piece of
    the hydrodynamic step active)."""
    import jaxmpm
    from jaxmpm.mpm.constitutive import TILLOTSON_LIBRARY, Tillotson, lame

    lam, mu = lame(bc.E_YOUNG, bc.NU)
    K = lam + 2.0 / 3.0 * mu
    fields = ("rho0", "A", "B", "E0", "a", "b", "alpha", "beta", "E_iv", "E_cv")
    row = dict(zip(fields, TILLOTSON_LIBRARY["basalt"]), rho0=bc.RHO, A=K, B=K)
    eos = Tillotson(names=("block",), dtype=dtype, **row)
    strength = jaxmpm.mpm.DruckerPrager(1e3, 0.6, 1e5, 1e3, dtype=dtype)
    return jaxmpm.mpm.Hydrodynamic(eos, mu, strength=strength, melt_energy=1e6)


def build(bc, n, checks, sort, dtype="float32", physics="elastic", block=0):

    import jaxmpm

    x, v, vol, mass, _ = bc.init_particles(n)
    if sort:  # particles sorted by cell: the scatter walks memory in order
        cell = np.floor(x / bc.DX).astype(np.int64)
        key = (cell[:, 0] * (bc.GRID + 1) + cell[:, 1]) * (bc.GRID + 1) + cell[:, 2]
        order = np.argsort(key, kind="stable")
        x, v = x[order], v[order]
    grid = jaxmpm.Grid((0.0, 0.0, 0.0), bc.DX, (bc.GRID,) * 3)
    mat = (
        jaxmpm.LinearElastic(bc.E_YOUNG, bc.NU, bc.RHO, dtype=dtype)
        if physics == "elastic"
        else hydrodynamic(bc, dtype)
    )
    p = jaxmpm.particles(x, v, mass, vol, dtype=dtype)
    if block:  # the cube fills the box's middle: room for every block it can reach
        grid = grid.sparse(p.x, block, headroom=4.0)
    walls = jaxmpm.BoxWalls((("slip", "slip"),) * 3, layers=bc.BOUND)
    model = jaxmpm.mpm_model(
        grid,
        mat,
        p,
        dt=bc.DT,
        boundaries=(walls,),
        body_force=jaxmpm.UniformBodyForce(bc.GRAVITY, dtype=dtype),
        mass_cutoff=0.0,
        checks=checks,
    )
    return model, jaxmpm.init_state(p)


def timed(fn, *args, repeats):
    import jax

    out = fn(*args)
    jax.block_until_ready(out)
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn(*args))
        ts.append(time.perf_counter() - t)
    return statistics.median(ts), min(ts), out


def memory(fn, *args):
    """Bytes XLA allocates for one call: temporaries + arguments + outputs."""
    import jax

    m = jax.jit(fn).lower(*args).compile().memory_analysis()
    if m is None:
        return None
    return int(m.temp_size_in_bytes + m.argument_size_in_bytes + m.output_size_in_bytes)


def bench_forward(bc, n, steps, repeats, checks, sort, physics="elastic", block=0):
    import equinox as eqx
    import jax

    import jaxmpm

    model, state = build(bc, n, checks, sort, physics=physics, block=block)
    run = eqx.filter_jit(lambda m, s: jaxmpm.repeated(lambda c: jaxmpm.step(m, c), steps)(s))
    t0 = time.perf_counter()
    jax.block_until_ready(run(model, state))
    compile_s = time.perf_counter() - t0
    med, mn, out = timed(run, model, state, repeats=repeats)
    return {
        "backend": f"jaxmpm-jax-{jax.__version__}-{jax.default_backend()}",
        "kernel": "musl8",
        "physics": physics,
        "n": n,
        "grid": bc.GRID,
        "block": block,
        "grid_rows": model.grid.num_nodes,
        "steps": steps,
        "checks": checks,
        "sorted": sort,
        "median_s": round(med, 4),
        "min_s": round(mn, 4),
        "ms_per_step": round(1e3 * med / steps, 3),
        "particle_steps_per_s": round(n * steps / med),
        "compile_s": round(compile_s, 2),
        "finite": bool(np.isfinite(np.asarray(out.particles.x)).all()),
    }, out


def bench_derivatives(bc, n, steps, repeats, checkpoints):
    """Forward run, reverse-mode gradient (treeverse checkpointing) and forward-mode jvp
    w.r.t. 3 parameters, of a shape-sensitive loss (second moment of the positions); reverse
    mode with JAX's own rule and with the hand-written adjoint
    (``MPM(rule=jaxmpm.mpm.FusedAdjoint())``)."""
    import dataclasses

    import equinox as eqx
    import jax
    import jax.numpy as jnp

    import jaxmpm

    model, state = build(bc, n, checks=False, sort=True)

    def loss(params, ck, rule=jaxmpm.mpm.Autodiff()):
        E, nu, vscale = params
        m = eqx.tree_at(
            lambda q: (q.materials.youngs_modulus, q.materials.poissons_ratio),
            model,
            (E[None], nu[None]),
        )
        m = dataclasses.replace(m, rule=rule)
        s = eqx.tree_at(lambda q: q.particles.v, state, state.particles.v * vscale)
        fin = jaxmpm.repeated(
            lambda c: jaxmpm.step(m, c),
            steps,
            checkpoints=ck,
            light_step=isinstance(rule, jaxmpm.mpm.FusedAdjoint),
        )(s)
        x = fin.particles.x
        xc = x - jnp.mean(x, axis=0)
        return jnp.mean(jnp.sum(xc * xc, axis=-1))

    p0 = jnp.asarray([bc.E_YOUNG, bc.NU, 1.0], jnp.float32)
    fwd = jax.jit(lambda p: loss(p, None))
    rev = jax.jit(jax.grad(lambda p: loss(p, checkpoints)))
    adj = jax.jit(jax.grad(lambda p: loss(p, checkpoints, jaxmpm.mpm.FusedAdjoint())))
    jvp3 = jax.jit(lambda p: jax.jacfwd(lambda q: loss(q, None))(p))
    out = {}
    for name, fn in (
        ("forward", fwd),
        ("grad_reverse", rev),
        ("grad_reverse_adjoint", adj),
        ("jacfwd_3", jvp3),
    ):
        med, mn, val = timed(fn, p0, repeats=repeats)
        out[name] = {
            "median_s": round(med, 4),
            "peak_bytes": memory(fn, p0),
            "finite": bool(np.isfinite(np.asarray(val)).all()),
        }
        if name.startswith("grad"):
            out[name]["value"] = np.asarray(val).tolist()
    f = out["forward"]
    rec = {
        "backend": f"jaxmpm-jax-{jax.__version__}-{jax.default_backend()}",
        "n": n,
        "steps": steps,
        "checkpoints": checkpoints,
        **{k: v for k, v in out.items()},
        "reverse_time_ratio": round(out["grad_reverse"]["median_s"] / f["median_s"], 2),
        "reverse_adjoint_time_ratio": round(
            out["grad_reverse_adjoint"]["median_s"] / f["median_s"], 2
        ),
        "adjoint_vs_autodiff_grad": float(
            np.max(
                np.abs(
                    np.asarray(out["grad_reverse_adjoint"].pop("value"))
                    - np.asarray(out["grad_reverse"]["value"])
                )
            )
            / np.max(np.abs(np.asarray(out["grad_reverse"]["value"])))
        ),
        "jacfwd3_time_ratio": round(out["jacfwd_3"]["median_s"] / f["median_s"], 2),
    }
    if f["peak_bytes"]:
        rec["reverse_memory_ratio"] = round(out["grad_reverse"]["peak_bytes"] / f["peak_bytes"], 2)
        rec["reverse_adjoint_memory_ratio"] = round(
            out["grad_reverse_adjoint"]["peak_bytes"] / f["peak_bytes"], 2
        )
        rec["jacfwd3_memory_ratio"] = round(out["jacfwd_3"]["peak_bytes"] / f["peak_bytes"], 2)
    return rec


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, nargs="+", default=[10000, 100000])
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--no-checks", action="store_true", help="drop the in-jit NaN/CFL checks")
    ap.add_argument("--unsorted", action="store_true", help="keep the reference's random order")
    ap.add_argument("--grad", action="store_true", help="also time reverse and forward mode")
    ap.add_argument(
        "--checkpoints",
        default="sqrt",
        help="reverse-mode checkpoints: sqrt (two-level), all, or an int (treeverse)",
    )
    ap.add_argument(
        "--physics",
        nargs="+",
        default=["elastic"],
        choices=("elastic", "hydrodynamic"),
        help="material models to time in turn (hydrodynamic: Tillotson, strength, melting, "
        "artificial viscosity and internal energy)",
    )
    ap.add_argument(
        "--block",
        type=int,
        nargs="+",
        default=[0],
        help="grids to time in turn: 0 the dense box, 2/4/8 block-sparse with that block size",
    )
    ap.add_argument("--taichi", action="store_true", help="run the Taichi reference too")
    ap.add_argument(
        "--taichi-python",
        default=sys.executable,
        help="python with taichi installed (for --taichi)",
    )
    ap.add_argument(
        "--ref-dir",
        default=DEFAULT_REF,
        help="directory of the Taichi reference (taichi_problem.py, "
        "taichi_musl_reference.py; default benchmarks/taichi)",
    )
    ap.add_argument(
        "--crosscheck",
        default="",
        help="Taichi --dump file (npz): compare final positions after --steps",
    )
    args = ap.parse_args()
    import jax

    jax.config.update("jax_enable_x64", True)  # the approach and the orbits need float64
    bc = load_problem(args.ref_dir)
    info = bc.machine_info()
    for n in args.n:
        for physics in args.physics:
            for block in args.block:
                rec, out = bench_forward(
                    bc,
                    n,
                    args.steps,
                    args.repeats,
                    not args.no_checks,
                    not args.unsorted,
                    physics,
                    block,
                )
                print(json.dumps({**rec, **info}), flush=True)
        if args.crosscheck:
            ref = np.load(args.crosscheck)
            if int(ref["n"]) == n and int(ref["steps"]) == args.steps:
                rec_u, out_u = bench_forward(bc, n, args.steps, 1, True, False)
                d = np.abs(np.asarray(out_u.particles.x) - ref["x"])
                print(
                    json.dumps(
                        {
                            "crosscheck": args.crosscheck,
                            "n": n,
                            "max_abs_dx_m": float(d.max()),
                            "max_abs_dx_over_cell": float(d.max() / bc.DX),
                        }
                    ),
                    flush=True,
                )
        if args.taichi:
            r = subprocess.run(
                [
                    args.taichi_python,
                    os.path.join(args.ref_dir, "taichi_musl_reference.py"),
                    "--kernel",
                    "musl8",
                    "--n",
                    str(n),
                    "--steps",
                    str(args.steps),
                    "--repeats",
                    str(args.repeats),
                ],
                capture_output=True,
                text=True,
                cwd=args.ref_dir,
            )
            lines = [ln for ln in r.stdout.splitlines() if ln.startswith("{")]
            print(lines[-1] if lines else json.dumps({"taichi_error": r.stderr[-500:]}), flush=True)
        if args.grad:
            ck = args.checkpoints if args.checkpoints in ("all", "sqrt") else int(args.checkpoints)
            print(
                json.dumps(bench_derivatives(bc, n, args.steps, max(1, args.repeats // 2), ck)),
                flush=True,
            )


if __name__ == "__main__":
    main()

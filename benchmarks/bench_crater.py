"""The vertical-impact validation, axisymmetric: peak shock pressure against Pierazzo et al.
(2008) and the transient crater against pi-group scaling, at several resolutions.

    python benchmarks/bench_crater.py --out crater.jsonl
    python benchmarks/bench_crater.py --only pressure --cells 8 16 --speed 5e3
    python benchmarks/bench_crater.py --table crater.jsonl     # the table again, from the file

``pressure``: a 1 km aluminium sphere into strengthless aluminium without gravity, the peak
pressure of the axis tracers (``jaxmpm.scenarios.vertical_impact``): the near-field plateau,
the decay exponent over 4-10 projectile radii and the value at 8 radii, against the codes
compared by Pierazzo et al. (2008).  ``crater``: the same impact under gravity
(``--pi2``, ``g a / U^2``): the transient crater's diameter at the pre-impact level, its
depth and its volume against the scaling of a strengthless, non-porous target (Schmidt &
Housen 1987; Holsapple 1993).  Each runs at every ``--cells`` (cells per projectile radius,
``--particles-per-cell`` along each axis, 2 by default) and prints one table row; ``--out``
writes one JSON line per run.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

#: Pierazzo et al. (2008), 5 km/s: P at 8 projectile radii [Pa] and its spread.
P8_PIERAZZO_5KMS = (3.2e9, 0.5e9)


def one(kind, cells, speed, pi2, courant, viscosity, well_balanced=False, ppc=2) -> dict:
    import jax
    import numpy as np

    import jaxmpm.mpm as M
    from jaxmpm.scenarios import vertical_impact as vi

    visc = None if viscosity is None else M.ArtificialViscosity(*viscosity)
    kw = dict(
        cells_per_radius=cells,
        courant=courant,
        viscosity=visc,
        speed=speed,
        well_balanced=well_balanced,
        particles_per_cell=ppc,
    )
    if kind == "pressure":
        setup = vi.vertical_impact(pi2=0.0, width=12.0, depth=12.0, **kw)
    else:
        setup = vi.vertical_impact(pi2=pi2, **kw)
    c = setup.config
    t0 = time.perf_counter()
    states, peak = vi.run(setup)
    jax.block_until_ready(states[-1])
    wall = time.perf_counter() - t0
    E0, E1 = (vi.energy(setup, s) for s in (states[0], states[-1]))
    K0 = float(M.kinetic_energy(states[0]))  # the impactor's
    rec = {
        "kind": kind,
        "speed_m_s": speed,
        "cells_per_radius": cells,
        "particles_per_radius": cells * c["particles_per_cell"],
        "courant": courant,
        "well_balanced": well_balanced,
        "viscosity": list(viscosity) if viscosity else None,
        "particles": c["particles"],
        "steps": setup.steps,
        "t_end_s": c["t_end"],
        "energy_change": (E1 - E0) / K0,
        "wall_s": round(wall, 1),
    }
    if kind == "pressure":
        pp = vi.peak_pressure(setup, peak)
        j = int(np.argmin(np.abs(pp.depth - 8.0)))
        ref = vi.PIERAZZO_2008.get(speed)
        rec.update(
            plateau_pa=pp.plateau,
            exponent=pp.exponent,
            p8_pa=float(pp.pressure[j]),
            reference=ref,
            profile=[pp.depth[::4].tolist(), pp.pressure[::4].tolist()],
        )
    else:
        cr = vi.crater(setup, states)
        rho = float(np.asarray(setup.model.materials.eos.rho0)[1])
        ref = vi.crater_scaling(c["radius"], speed, c["gravity"], rho, rho)
        rec.update(
            pi2=pi2,
            diameter_m=cr.diameter,
            depth_m=cr.depth,
            volume_m3=cr.volume,
            time_s=cr.time,
            peaked=cr.peaked,
            reference=ref._asdict(),
        )
    return rec


def row(r) -> str:
    head = (
        f"| {r['kind']} | {r['speed_m_s'] / 1e3:.0f} | {r['cells_per_radius']} "
        f"({r['particles_per_radius']}) | {r['courant']:g} | {r['viscosity'] or 'default'}"
        f"{' (well-balanced)' if r.get('well_balanced') else ''} "
    )
    tail = f"| {r['energy_change']:+.2%} | {r['particles']} x {r['steps']} | {r['wall_s']:.0f} |"
    if r["kind"] == "pressure":
        ref = r["reference"]
        refs = f"{ref[0] / 1e9:.1f} +- {ref[1] / 1e9:.1f}; n {ref[2]} +- {ref[3]}" if ref else "-"
        p8 = f"{r['p8_pa'] / 1e9:.2f}"
        if r["speed_m_s"] == 5e3:
            p8 += f" (ref {P8_PIERAZZO_5KMS[0] / 1e9:.1f} +- {P8_PIERAZZO_5KMS[1] / 1e9:.1f})"
        body = (
            f"| plateau {r['plateau_pa'] / 1e9:.1f} GPa, n = {r['exponent']:.2f}, P(8a) = "
            f"{p8} GPa | {refs} "
        )
    else:
        ref = r["reference"]
        body = (
            f"| pi2 = {r['pi2']:g}: D = {r['diameter_m'] / 1e3:.2f} km "
            f"({r['diameter_m'] / ref['diameter'] - 1:+.0%}), depth {r['depth_m'] / 1e3:.2f} km "
            f"({r['depth_m'] / ref['depth'] - 1:+.0%}), V = {r['volume_m3'] / 1e9:.1f} km^3 "
            f"({r['volume_m3'] / ref['volume'] - 1:+.0%}) at {r['time_s']:.2f} s | D "
            f"{ref['diameter'] / 1e3:.2f} km, depth {ref['depth'] / 1e3:.2f} km, V "
            f"{ref['volume'] / 1e9:.1f} km^3 "
        )
        if not r.get("peaked", True):
            body = body.replace(" at ", " (volume still growing at the end) at ", 1)
    return head + body + tail


HEADER = (
    "| case | U [km/s] | cells (particles) per radius | C | viscosity (C_Q, C_L) | measured "
    "| reference | energy change / impactor's KE | particles x steps | wall [s] |\n"
    "|---|---|---|---|---|---|---|---|---|---|"
)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--only", choices=("pressure", "crater"), nargs="+", default=None)
    ap.add_argument("--cells", type=int, nargs="+", default=[5, 10])
    ap.add_argument("--speed", type=float, default=5e3, help="[m/s]")
    ap.add_argument("--pi2", type=float, default=3e-3, help="g a / U^2 of the crater runs")
    ap.add_argument("--courant", type=float, default=0.3)
    ap.add_argument(
        "--particles-per-cell", type=int, default=2, help="particles per cell along each axis"
    )
    ap.add_argument(
        "--viscosity", type=float, nargs=2, default=None, help="C_Q C_L (default: the model's)"
    )
    ap.add_argument(
        "--well-balanced",
        action="store_true",
        help="assemble the forces against the lithostatic reference (jaxmpm.mpm.ColumnReference)",
    )
    ap.add_argument("--out", help="write JSON lines here")
    ap.add_argument("--table", help="only print the table of a file written by --out")
    args = ap.parse_args()
    print(HEADER)
    if args.table:
        with open(args.table) as f:
            for line in f:
                print(row(json.loads(line)))
        return
    import jax

    print(
        f"<!-- {time.strftime('%Y-%m-%d')}, {platform.node()}, {os.cpu_count()} cores, "
        f"jax {jax.__version__} {jax.default_backend()} -->"
    )
    for kind in args.only or ("pressure", "crater"):
        for cells in args.cells:
            r = one(
                kind,
                cells,
                args.speed,
                args.pi2,
                args.courant,
                args.viscosity,
                args.well_balanced,
                args.particles_per_cell,
            )
            print(row(r), flush=True)
            if args.out:
                with open(args.out, "a") as f:
                    f.write(json.dumps(r) + "\n")


if __name__ == "__main__":
    main()

"""``jaxmpm info``: a summary of any of the project's files."""

from __future__ import annotations

import datetime
import json


def status(attrs) -> str:
    """The file's status; for a ``running`` file whose writer is gone, why, and when it
    last wrote."""
    from ..io._base import writer_gone

    status = str(attrs.get("status", "?"))
    if status == "running":
        gone = writer_gone(attrs)
        beat = attrs.get("heartbeat")
        if beat is not None and not isinstance(beat, str):  # POSIX time [s]
            beat = datetime.datetime.fromtimestamp(float(beat), datetime.UTC)
            beat = beat.isoformat(timespec="seconds")
        if gone:
            more = "; run --resume continues it" if attrs.get("kind") == "grazing" else ""
            status += f" ({gone}; last written {beat}{more})"
        elif beat is not None:
            status += f" (last written {beat})"
    return status


def cmd_info(args) -> int:
    from ..io import read, readable

    with readable(args.file), read(args.file) as f:
        rc = _info(args, f)
        if "provenance_json" in f.attrs:
            made = provenance_line(json.loads(f.attrs["provenance_json"]))
            created = f" on {f.attrs['created']}" if "created" in f.attrs else ""
            print(f"made by:     {made}{created}")
        return rc


def provenance_line(p: dict) -> str:
    """One line of a file's provenance (:func:`jaxmpm.io._base.provenance`)."""
    c = str(p.get("git_commit", ""))
    commit = f" ({c[:12]}{'-dirty' if c.endswith('-dirty') else ''})" if c else ""
    flags = f", XLA_FLAGS {p['xla_flags']!r}" if p.get("xla_flags") else ""
    return (
        f"jaxmpm {p.get('jaxmpm_version')}{commit}, jax {p.get('jax_version')} / jaxlib "
        f"{p.get('jaxlib_version')}, {p.get('backend')} ({p.get('device_kind')} x "
        f"{p.get('device_count')}), x64 {'on' if p.get('x64') else 'off'}{flags}, Python "
        f"{p.get('python')} on {p.get('host')}"
    )


def _info(args, f) -> int:
    import numpy as np

    if f.attrs.get("kind") in ("fit", "ensemble", "fit-properties"):
        from . import _fit

        return {
            "fit": _fit.info,
            "ensemble": _fit.info_ensemble,
            "fit-properties": _fit.info_properties,
        }[f.attrs["kind"]](args.file, f)
    if f.attrs.get("kind") == "convergence":
        from ._converge import info

        return info(args.file, f)
    if f.attrs.get("kind", "mpm") == "orbits":
        return _info_orbits(args.file, f)
    if f.attrs.get("kind", "mpm") == "grazing":
        return _info_grazing(args.file, f)
    a = f.attrs
    cfg = json.loads(f["config"].attrs["config_json"])
    print(
        f"file:        {args.file} (schema {int(a['schema_version'])}, jaxmpm "
        f"{a['jaxmpm_version']})"
    )
    print(f"scenario:    {a['scenario']}   status: {status(a)}")
    print(
        f"steps:       {int(a['steps_done'])} of {int(a['steps_total'])}, "
        f"dt = {float(a['dt']):.6g} s"
    )
    g = f["grid"].attrs
    n = f["particles/mass"].shape[0]
    print(
        f"grid:        {tuple(int(c) for c in g['cells'])} cells, dx = {float(g['dx']):.6g} "
        f"m; {n} particles; materials: {', '.join(map(str, f['materials'].attrs['names']))}"
    )
    print("config:      " + ", ".join(f"{k}={v}" for k, v in sorted(cfg.items())))
    d = f["diagnostics"]
    if "time" in d and d["time"].shape[0]:
        t = d["time"][:]
        e = d["kinetic_energy"][:] + d["strain_energy"][:]
        if "internal_energy" in d:  # schema 2
            e = e + d["internal_energy"][:]
        p = d["momentum"][:]
        unit = d["kinetic_energy"].attrs["units"]
        print(
            f"time:        {t[0]:.6g} .. {t[-1]:.6g} s ({len(t)} diagnostic rows, "
            f"{f['snapshots/time'].shape[0]} snapshots)"
        )
        print(
            f"energy:      initial {e[0]:.6g} {unit}, final {e[-1]:.6g} {unit}; "
            f"max |drift| {100 * np.max(np.abs(e - e[0])) / abs(e[0]):.3g} %"
            if e[0]
            else f"energy: initial 0, final {e[-1]:.6g} {unit}"
        )
        print(
            f"kinetic:     min {d['kinetic_energy'][:].min():.6g} {unit}, strain: max "
            f"{d['strain_energy'][:].max():.6g} {unit}"
        )
        print(
            f"momentum:    initial {np.array2string(p[0], precision=6)}, max |change| "
            f"{np.max(np.abs(p - p[0])):.3g} {d['momentum'].attrs['units']}"
        )
        print(
            f"mass:        max |change| {np.max(np.abs(d['mass'][:] - d['mass'][0])):.3g} "
            f"{d['mass'].attrs['units']}"
        )
        names = [str(x) for x in f["bodies"].attrs["names"]]
        body, mass = f["particles/body"][:], f["particles/mass"][:]
        bm = d["body_momentum"]
        for b, name in enumerate(names):
            mb = mass[body == b].sum()
            print(
                f"body {name}: centre-of-mass velocity "
                f"{np.array2string(bm[0, b] / mb, precision=4)} -> "
                f"{np.array2string(bm[-1, b] / mb, precision=4)} m/s"
            )
    return 0


def _info_orbits(path, f) -> int:

    from ..gravity.capture import moon_table
    from ..io import read_fragments

    a = f.attrs
    cfg = json.loads(f["config"].attrs["config_json"])
    print(f"file:        {path} (schema {int(a['schema_version'])}, jaxmpm {a['jaxmpm_version']})")
    print(f"scenario:    {a['scenario']}   status: {status(a)}")
    print(
        f"particles:   {int(a['particles_done'])} of {int(a['particles_total'])} propagated "
        f"for {cfg['t_end']:.6g} s (J2 {'on' if cfg['j2'] else 'off'}, rtol {cfg['rtol']:g})"
    )
    print("config:      " + ", ".join(f"{k}={v}" for k, v in sorted(cfg.items())))
    out = f["outcome"]
    if "class" not in out:
        print("outcome:     (no chunk finished)")
        return 0
    cls, mass = out["class"][:], f["initial/mass"][: out["class"].shape[0]]
    names = [str(c) for c in out.attrs["classes"]]
    total = mass.sum()
    for k, name in enumerate(names):
        m = mass[cls == k].sum()
        print(
            f"{name + ':':<13}{int((cls == k).sum()):>8d} particles, {m:.4g} kg "
            f"({100 * m / total:.3g} % of the mass)"
        )
    if "fragments" in f:
        g = f["fragments"]
        frags = read_fragments(g)
        print(
            f"fragments:   {len(frags)} (friends-of-friends, linking length "
            f"{float(g.attrs['linking_length']):.4g} m); largest:"
        )
        print(moon_table(frags))
    else:
        print("fragments:   not computed (run incomplete)")
    return 0


def _info_grazing(path, f) -> int:
    import numpy as np

    from ..gravity.capture import moon_table
    from ..io import read_fragments

    a = f.attrs
    cfg = json.loads(f["config"].attrs["config_json"])
    n = f["particles/mass"].shape[0]
    print(f"file:        {path} (schema {int(a['schema_version'])}, jaxmpm {a['jaxmpm_version']})")
    print(f"scenario:    {a['scenario']}   status: {status(a)}   stage: {a['stage']}")
    print(
        f"MPM phase:   {int(a['steps_done'])} of {int(a['steps_total'])} steps, dt = "
        f"{float(a['dt']):.4g} s, from t = {float(a['entry_time']):.4g} s (zone entry); "
        f"{n} particles, grid {tuple(int(c) for c in f['grid'].attrs['cells'])} cells of "
        f"{float(f['grid'].attrs['dx']) / 1e3:.4g} km"
    )
    print(
        f"impact:      preset {cfg['preset']}, angle {cfg['angle']} deg, speed "
        f"{cfg['speed']} m/s, azimuth {cfg['azimuth']} deg, mass "
        f"{float(f['particles/mass'][:][f['particles/body'][:] == 1].sum()):.4g} kg, "
        f"cores {cfg['cores']}"
    )
    layers = ", ".join(
        f"{name} {cfg[f'{name}_thickness'] / 1e3:g} km"
        for name in ("topsoil", "ice", "soil")
        if cfg.get(f"{name}_thickness", 0) > 0
    )
    print(  # older files lack the later keys: their runs had these defaults' behaviour
        f"target:      {cfg.get('physics', 'elastic')}; {layers}; sides "
        f"{cfg.get('sides', 'free')}, base {cfg.get('base', 'reflecting')}, rest "
        f"{cfg.get('rest', 'plain')}; rotation {'on' if cfg.get('rotation') else 'off'}"
    )
    b = f["budget"]
    ga = f["grid"].attrs
    if int(ga.get("block", 0)) and "grid_blocks" in b and len(b["grid_blocks"]):
        print(
            f"grid:        block-sparse, blocks of {int(ga['block'])}^3 nodes: at most "
            f"{int(np.max(b['grid_blocks'][:]))} of its {int(ga['capacity'])} blocks in use"
        )
    if "time" in b:
        i = -1
        total = float(b["mass_on_grid"][0] + b["mass_free"][0] + b["mass_landed"][0])
        print(
            f"budget:      at t = {b['time'][i]:.4g} s: on grid {b['mass_on_grid'][i]:.4g} kg, "
            f"free {b['mass_free'][i]:.4g} kg, landed {b['mass_landed'][i]:.4g} kg "
            f"(total {total:.6g} kg)"
        )
        if "peak_pressure" in b:  # schema 2
            names = [str(n) for n in f["materials"].attrs["names"]]
            melted = b["melted_mass"][i]
            print(
                f"shock:       peak pressure on the grid {float(np.max(b['peak_pressure'][:])):.4g}"
                " Pa; melted " + ", ".join(f"{n} {float(m):.4g} kg" for n, m in zip(names, melted))
            )
    if "outcome" not in f:
        print(
            "outcome:     not yet (run incomplete; continue with jaxmpm run grazing-mars "
            f"--out {path} --resume)"
        )
        return 0
    t = f["outcome/trench"]
    w = t["width"][:]
    dug = np.nonzero(w > 0)[0]
    print(
        f"trench:      length {float(t['length'][()]) / 1e3:.1f} km, max depth "
        f"{float(t['max_depth'][()]) / 1e3:.2f} km, volume {float(t['volume'][()]):.4g} m^3, "
        f"ice exposed over {float(t['ice_exposed_area'][()]) / 1e6:.4g} km^2"
    )
    if "smooth_depth" in t:  # the map the losses fit
        print(
            f"smooth map:  max depth {float(np.max(t['smooth_depth'][:])) / 1e3:.2f} km, "
            f"volume {float(t['soft_volume'][()]):.4g} m^3 (the observable the fits use)"
        )
    if len(dug):
        seg = w[dug[0] : dug[-1] + 1]
        k = max(1, len(seg) // 3)  # about a third at each end; the rest is the middle
        mid = seg[k : len(seg) - k] if len(seg) > 2 * k else seg
        print(
            f"width:       mean {np.mean(np.r_[seg[:k], seg[-k:]]) / 1e3:.0f} km over the "
            f"first and last {k} bins, {np.mean(mid) / 1e3:.0f} km over the middle "
            f"{len(mid)}, max {seg.max() / 1e3:.0f} km (along {len(seg)} bins)"
        )
    e = f["outcome/ejecta"]
    print(
        f"ejecta:      captured {float(e['captured_mass'][()]):.4g} kg, escaped "
        f"{float(e['escaped_mass'][()]):.4g} kg, re-impacted "
        f"{float(e['reimpacted_mass'][()]):.4g} kg, still on the grid "
        f"{float(e['grid_mass'][()]):.4g} kg"
    )
    if "shock" in f["outcome"]:
        sh = f["outcome/shock"]
        names = [str(n) for n in sh.attrs["materials"]]
        print(
            "melted:      at the end of the MPM phase "
            + ", ".join(f"{n} {float(m):.4g} kg" for n, m in zip(names, sh["melted_mass"][:]))
        )
    g = f["outcome/fragments"]
    frags = read_fragments(g)
    print(
        f"fragments:   {len(frags)} captured (friends-of-friends, linking length "
        f"{float(g.attrs['linking_length']) / 1e3:.4g} km)"
    )
    print(moon_table(frags))
    return 0

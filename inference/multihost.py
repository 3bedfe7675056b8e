"""A multi-host ensemble with ``jax.distributed``: a runnable example.

On each of N hosts (or N processes on one machine), with the same arguments except
``--process-id``::

    python -m inference.multihost --coordinator HOST0:1234 --num-processes N --process-id K

Under Slurm, Open MPI and the other launchers that JAX detects, give none of the three: each
process then learns its rank, the process count and the coordinator from the launcher
(``srun python -m inference.multihost``).  To try it on one machine, let it start the N
processes itself::

    python -m inference.multihost --launch 2 --small

Every process initialises ``jax.distributed`` and then makes the same call as on one
machine, ``inference.ensemble(xs, cfg, out=...)``: its one code path
(:func:`inference.sharded_map`) splits the batch of impact parameters over *all* devices
of all processes (a 1-D mesh ``"batch"``), each process supplying the rows of its own
devices; every device computes its rows; ``multihost_utils.process_allgather`` brings the
summaries back to every process, and process 0 writes the HDF5 file block by block (an
interrupted ensemble resumes with ``resume=True``).  On CPUs the cross-process
collectives use gloo (``jax_cpu_collectives_implementation``); on GPUs, NCCL.

For a sweep of independent runs a job array needs no collectives at all: each task runs
``jaxmpm run grazing-mars --set angle=... --out run_$SLURM_ARRAY_TASK_ID.h5``.
"""

from __future__ import annotations

import argparse
import math
import os
import subprocess
import sys

#: The coordinator of the processes that ``--launch`` starts on this machine.
LOCAL_COORDINATOR = "localhost:12355"


def small_config():
    """The reduced configuration of ``--small`` (600 patch particles, 15 s of MPM)."""
    import jaxmpm

    return jaxmpm.GrazingConfig().replace(
        length=600e3,
        width=300e3,
        spacing=30e3,
        impactor_particles=33,
        layers=(("topsoil", 10e3), ("ice", 10e3), ("soil", 20e3)),
        mpm_duration=15.0,
        t_end=3000.0,
        height=400e3,
        zone_radius=60e3,
        dtype="float64",
    )


def run(args) -> None:
    import jax

    # CPU collectives between processes (harmless on GPUs, where NCCL is used); asking
    # for the backend here would initialise it before jax.distributed, which is refused
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    # only what the user gave: with none, JAX detects the cluster (Slurm, Open MPI, ...)
    given = dict(
        coordinator_address=args.coordinator,
        num_processes=args.num_processes,
        process_id=args.process_id,
    )
    jax.distributed.initialize(**{k: v for k, v in given.items() if v is not None})
    jax.config.update("jax_enable_x64", True)
    import numpy as np

    import inference as inf
    import jaxmpm

    cfg = small_config() if args.small else jaxmpm.GrazingConfig()
    xs = inf.grid(np.radians(np.linspace(10, 60, args.members)), [10e3], [cfg.nominal_mass])
    # the same call as on one machine: the rows split over every process's devices
    res = inf.ensemble(xs, cfg, out=args.out)
    if jax.process_index() == 0:
        print(
            f"{len(xs)} members on {jax.device_count()} devices in {jax.process_count()} processes"
        )
        for x, v in zip(xs, res.trench_volume):
            print(f"  angle {math.degrees(x[0]):5.1f} deg: trench volume {v:.4g} m^3")
        if args.out:
            print(f"wrote {args.out}")
    jax.distributed.shutdown()


def main(argv=None):
    ap = argparse.ArgumentParser(description="multi-host ensemble example (jax.distributed)")
    ap.add_argument(
        "--coordinator",
        default=None,
        help="HOST:PORT of process 0 (default: JAX's cluster detection; with --launch, "
        f"{LOCAL_COORDINATOR})",
    )
    ap.add_argument("--num-processes", type=int, default=None, help="(default: detected)")
    ap.add_argument("--process-id", type=int, default=None, help="(default: detected)")
    ap.add_argument(
        "--launch",
        type=int,
        default=0,
        metavar="N",
        help="start N local processes running this example",
    )
    ap.add_argument("--members", type=int, default=4)
    ap.add_argument("--small", action="store_true", help="the reduced test configuration")
    ap.add_argument("--out", help="HDF5 file (written by process 0)")
    args = ap.parse_args(argv)
    if args.launch:
        common = (
            [
                sys.executable,
                "-m",
                "inference.multihost",
                "--coordinator",
                args.coordinator or LOCAL_COORDINATOR,
                "--num-processes",
                str(args.launch),
                "--members",
                str(args.members),
            ]
            + (["--small"] if args.small else [])
            + (["--out", args.out] if args.out else [])
        )
        env = dict(os.environ, JAX_PLATFORMS=os.environ.get("JAX_PLATFORMS", "cpu"))
        procs = [
            subprocess.Popen(common + ["--process-id", str(k)], env=env) for k in range(args.launch)
        ]
        codes = [p.wait() for p in procs]
        sys.exit(max(codes))
    run(args)


if __name__ == "__main__":
    main()

"""The lubrication operator on the host and on the torch device: assembly and application cost.

    python benchmarks/bench_lubrication_device.py                      # N = 300 1000 6875, this machine
    python benchmarks/bench_lubrication_device.py --sizes 1000 6875 27500 --out /tmp/l.md   # e.g. on a GPU

Per step a lubricated solve builds its operator once (candidate pairs, gaps, table look-ups,
3 x 3 blocks, sparse assembly, the Chebyshev preconditioner's scaling and interval) and applies
R_lub and the preconditioner once per GMRES iteration (4-5 per step). This benchmark times both
at a dense random start (phi_B = 0.4, walls, the channel geometry of bench_fcm_dynamics.py: the
paper's 30a x 40a x 60a at N = 6875) for each array backend this machine has: the host operator
(particles.near_field.lubrication.LubricationOperator, NumPy and scipy sparse), torch on the CPU and, when
torch sees a GPU, torch on CUDA (particles.backends.torch_lubrication.TorchLubrication). Best of
``--repeat`` after one warm-up (torch-CUDA synchronised before each clock read). Each device
row also gives the largest difference of its R_lub y and P y from the host's, relative to the
host's largest entry (a check that the timed code computes the same thing). Writes
out/benchmarks/lubrication_device.md (or ``--out``) and its JSON beside it (harness.record); its
ratios, per N and device: the host's build time over the device's ('x host').
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from bench_fcm_dynamics import geometry
from harness import command, parser, record
from machine import machine, results_dir
from particles.motion.initial import composition, random_start
from particles.near_field.lubrication import Correction, LubricationOperator

RESULTS = results_dir()  # out/benchmarks/, or benchmarks/results/ with --record (machine.py)
SMALLEST = ["--sizes", "300", "--repeat", "1"]


def best(fn, repeat, sync=lambda: None):
    fn()
    sync()
    out = np.inf
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        sync()
        out = min(out, time.perf_counter() - t)
    return out


def rel(a, b):
    return float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-300))


def measure(n, devices, repeat, host_max):
    lengths = np.array(geometry(n))
    comp = composition(*lengths, 0.4)
    pos = random_start(comp, lengths, True, seed=0)
    corr = Correction.for_radii(comp.radii, comp.radii.min() / 3.0)
    y = np.random.default_rng(1).normal(size=6 * comp.n)
    rows = []
    host = None
    if comp.n <= host_max:
        def build():
            op = LubricationOperator(pos, comp.radii, lengths, True, 1.0, corr)
            return op, op.preconditioner("chebyshev")
        t_build = best(build, repeat)
        op, pc = build()
        host = (op.matrix @ y, pc(y))
        rows.append(dict(backend="host (NumPy)", build=t_build, resistance=best(lambda: op.matrix @ y, repeat),
                         precondition=best(lambda: pc(y), repeat), pairs=len(op.pairs), walls=len(op.wall_idx),
                         degree=op.chebyshev_parts()[-1], error=None))
    for name in devices:
        import torch

        from particles.backends.torch_lubrication import DeviceCorrection, TorchLubrication

        device = torch.device(name)
        sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)
        dc = DeviceCorrection(corr, device)
        make = lambda: TorchLubrication(pos, comp.radii, lengths, True, 1.0, dc, device)  # noqa: E731
        t_build = best(make, repeat, sync)
        dev = make()
        out = (dev.resistance(y), dev.precondition(y))
        err = max(rel(out[0], host[0]), rel(out[1], host[1])) if host else None
        rows.append(dict(backend=f"torch ({name})", build=t_build, resistance=best(lambda: dev.resistance(y), repeat),
                         precondition=best(lambda: dev.precondition(y), repeat), pairs=len(dev.i),
                         walls=len(dev.wall_idx), degree=dev.degree, error=err))
    for r in rows:
        r["n"] = comp.n
    return rows


def main(argv=None):
    ap = parser(__doc__)
    ap.add_argument("--sizes", type=int, nargs="*", default=[300, 1000, 6875])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--host-max", type=int, default=30000, help="largest N also built on the host")
    ap.add_argument("--out", type=Path, default=RESULTS / "lubrication_device.md",
                    help="the table (its JSON beside it)")
    args = ap.parse_args(argv)
    argv = sys.argv[1:] if argv is None else argv
    try:
        import torch

        torch.set_num_threads(max(1, min(torch.get_num_threads(), 2)))
        devices = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])
        gpu = torch.cuda.get_device_name(0) if torch.cuda.is_available() else "none"
    except ImportError:
        devices, gpu = [], "none (torch missing)"
    lines = ["# Lubrication operator: host against torch device", "",
             f"Command: `{command('lubrication_device', argv)}`; {machine()}; "
             f"GPU: {gpu}; {time.strftime('%Y-%m-%d %H:%M')}.", "",
             "Dense random start, phi_B = 0.4, walls, grid a/3. 'build': the whole operator with its Chebyshev "
             "preconditioner (candidate pairs on the host's k-d tree in every row), once per step; 'R_lub y' and "
             "'P y': one application each, once per GMRES iteration (4-5 per step), vectors from and to the host. "
             "Best of the repeats after a warm-up. 'x host': the host's build time over this row's. 'difference': "
             "largest |R_lub y, P y| difference from the host's, relative.", "",
             "| N | pairs | wall spheres | degree | backend | build s | x host | R_lub y ms | P y ms | difference |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    every, ratios = [], {}
    for n in args.sizes:
        rows = measure(n, devices, args.repeat, args.host_max)
        every += rows
        host = rows[0]["build"] if rows[0]["backend"].startswith("host") else None
        for r in rows:
            ratio = f"{host / r['build']:.2f}" if host else "-"
            err = "-" if r["error"] is None else f"{r['error']:.1e}"
            line = (f"| {r['n']} | {r['pairs']} | {r['walls']} | {r['degree']} | {r['backend']} | {r['build']:.4f} | "
                    f"{ratio} | {1e3 * r['resistance']:.2f} | {1e3 * r['precondition']:.2f} | {err} |")
            print(line, flush=True)
            lines.append(line)
            if host and not r["backend"].startswith("host"):
                ratios[f"N = {r['n']}, {r['backend']}: host build time / device build time"] = host / r["build"]
    record(args.out.stem, ratios=ratios, values={"rows": every}, markdown="\n".join(lines), results=args.out.parent,
           argv=argv, study="lubrication_device")


if __name__ == "__main__":
    main()

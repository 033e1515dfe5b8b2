"""What the ensemble's Dask harness itself costs while its members run: Dask's defaults against the ensemble's settings.

    python benchmarks/bench_ensemble_overhead.py [--workers 2 4] [--seconds 20] [--rounds 2]

`suspflow ensemble` runs each member as a process of its own; the LocalCluster's workers only start
them and wait (hours) on their output. Everything the scheduler and the waiting workers do is taken
from the members' cores. This study starts a LocalCluster of ``--workers`` single-threaded workers,
gives each a task that waits (a sleep, as a worker waits on its member), and measures the CPU time of
this process (the scheduler and client) and of the worker processes over ``--seconds`` of wall time:
once with Dask's default settings and once through ``suspflow.ensemble.connect`` (the ensemble's
LOCAL_CLUSTER_CONFIG: no statistical profiler, 500 ms ticks, a 5 s system monitor), the two
alternating over ``--rounds`` in one run. Reported: the harness's CPU as a percentage of one core,
and the ratio default / ensemble (larger is better: the CPU the settings give back to the members).
Writes out/benchmarks/ensemble_overhead.{md,json} (benchmarks/results/ with --record).
"""

from __future__ import annotations

import logging
import statistics
import sys
import time

from harness import parser, record
from machine import machine, results_dir

RESULTS = results_dir()  # out/benchmarks/, or benchmarks/results/ with --record (machine.py)
SMALLEST = ["--workers", "1", "--seconds", "2", "--rounds", "1"]


def _wait(seconds):
    time.sleep(seconds)
    return 0


def harness_cpu(kind, workers, seconds):
    """CPU seconds per wall second of this process and its worker processes, while every worker waits."""
    import psutil
    from dask.distributed import Client, LocalCluster

    from suspflow.ensemble import connect

    if kind == "default":
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=":0",
                               scheduler_kwargs={"dashboard": False}, silence_logs=logging.CRITICAL + 10)
        client = Client(cluster)
    else:
        client, cluster, _, _, _ = connect(workers=workers, members=workers)
    try:
        futures = [client.submit(_wait, seconds + 10, pure=False) for _ in range(workers)]
        time.sleep(2.0)                              # the tasks have started; the cluster is settled
        me = psutil.Process()
        procs = [me] + me.children(recursive=True)
        t0 = {p.pid: sum(p.cpu_times()[:2]) for p in procs}
        w0 = time.perf_counter()
        time.sleep(seconds)
        t1 = {p.pid: sum(p.cpu_times()[:2]) for p in procs if p.is_running()}
        wall = time.perf_counter() - w0
        del futures
    finally:
        client.close()
        cluster.close()
    return sum(t1[k] - t0[k] for k in t1) / wall


def main(argv=None):
    ap = parser(__doc__)
    ap.add_argument("--workers", type=int, nargs="*", default=[2, 4])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--rounds", type=int, default=2)
    args = ap.parse_args(argv)
    argv = sys.argv[1:] if argv is None else argv
    if not (args.workers and all(w >= 1 for w in args.workers) and args.seconds > 0 and args.rounds >= 1):
        ap.error("--workers: integers >= 1; --seconds: > 0; --rounds: >= 1")
    lines = ["# The ensemble's Dask harness while its members run", "",
             f"Command: `python benchmarks/bench_ensemble_overhead.py {' '.join(argv)}`; {machine()}; "
             f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}.", "",
             "A LocalCluster of single-threaded workers, each waiting in a task (as a worker waits on its member "
             f"process), over {args.seconds:g} s: the CPU of the scheduler + client process and the worker "
             "processes, in % of one core, with Dask's defaults and with the ensemble's settings "
             "(suspflow.ensemble.LOCAL_CLUSTER_CONFIG), alternating, median over the rounds.", "",
             "| workers | rounds | Dask defaults [% of a core] | ensemble settings [% of a core] | ratio |",
             "|---|---|---|---|---|"]
    ratios, rows = {}, []
    for w in args.workers:
        got = {"default": [], "ensemble": []}
        for _ in range(args.rounds):
            for kind in ("default", "ensemble"):
                got[kind].append(harness_cpu(kind, w, args.seconds))
                print(f"workers {w}: {kind}: {100 * got[kind][-1]:.1f} % of a core", flush=True)
        d, e = statistics.median(got["default"]), statistics.median(got["ensemble"])
        ratio = d / max(e, 1e-6)
        ratios[f"workers_{w}"] = ratio
        rows.append(dict(workers=w, default=got["default"], ensemble=got["ensemble"], ratio=ratio))
        lines.append(f"| {w} | {args.rounds} | {100 * d:.1f} | {100 * e:.1f} | {ratio:.1f} |")
    text = "\n".join(lines) + "\n"
    print(text)
    record("ensemble_overhead", ratios=ratios, values={"rows": rows}, markdown=text, results=RESULTS, argv=argv)
    return ratios


if __name__ == "__main__":
    main()

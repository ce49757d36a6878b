"""Wall time of impairment sweeps on the available cores (``wavehil sweep`` machinery).

1. The issue's 8-run sweep: delay 0/500 ms × loss 0/0.2 × passive/naive, 25 s runs
   (acceptance: under 2 minutes on 2 cores, every passive run stable, naive at 500 ms unstable).
2. A 200-run grid of 30 s runs: delay 0..1000 ms (10 values) × loss 0/0.1/0.2/0.3/0.5 ×
   jitter 0/50 ms × passive/naive (goal: <= 5 minutes).
3. Executors: runs/s of a 1000-run grid of 2 s runs (the 200-run grid × 5 seeds) on the local
   pool and on a Dask cluster of two local workers (``wavehil sweep --dask``; a scheduler and two
   one-thread workers started on loopback here); ``--quick``: a 20-run grid.  Needs the ``dask``
   extra.  The rows of the two must be identical but for their wall-clock columns.

Wall times include the worker pool start-up (forkserver + numba cache load), as a user sees
them. No assertions: figures are printed.

    python bench/bench_sweep.py            # all three
    python bench/bench_sweep.py --quick    # the 8-run sweep and the 20-run executor comparison
    python bench/bench_sweep.py --jobs 4 --out DIR   # keep results.csv + plots in DIR
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

from wavehil.app.sweep import DEFAULT_SETPOINT, build_grid, plot_sweep, point_config, run_sweep, write_results  # noqa: E402


def sweep(name, delays, losses, jitters, duration, jobs, out_dir, plots):
    points = build_grid(delays, losses, jitters, ["passive", "naive"], ["budget"], [0])
    items = [(p, point_config(p, duration, (DEFAULT_SETPOINT,))) for p in points]
    t0 = time.perf_counter()
    rows = run_sweep(items, jobs=jobs, progress=True)
    wall = time.perf_counter() - t0
    d = os.path.join(out_dir, name)
    write_results(d, rows)
    if plots:
        plot_sweep(d, rows)
    simulated = sum(r["simulated_s"] or 0.0 for r in rows)
    print(
        f"{name}: {len(rows)} runs of {duration:g} s on {jobs} worker(s): wall {wall:.1f} s, "
        f"{len(rows) / wall:.2f} runs/s, {simulated / wall:.0f} simulated s per wall s  -> {d}"
    )
    for ctrl in ("passive", "naive"):
        g = [r for r in rows if r["controller"] == ctrl]
        unstable = sorted({(r["delay_ms"], r["loss"], r["jitter_ms"]) for r in g if not r["stable"]})
        print(
            f"  {ctrl:8s} {sum(1 for r in g if r['stable'])}/{len(g)} stable"
            + (
                f"; unstable at (delay, loss, jitter) {unstable[:12]}{' …' if len(unstable) > 12 else ''}"
                if unstable
                else ""
            )
        )
    return wall, rows


def executors(n_runs, duration, jobs, out_dir):
    """runs/s of one ``n_runs`` grid on the local pool and on a Dask cluster of two local workers."""
    from tests.support import LocalDaskCluster
    from wavehil.app.sweep import DaskCluster, LocalPool

    seeds = {20: [0], 1000: [0, 1, 2, 3, 4]}.get(n_runs, [0])
    delays = [0, 100, 200, 300, 400, 500, 600, 700, 850, 1000] if n_runs == 1000 else [0, 250, 500, 750, 1000]
    losses = [0, 0.1, 0.2, 0.3, 0.5] if n_runs == 1000 else [0, 0.2]
    jitters = [0, 50] if n_runs == 1000 else [0]
    points = build_grid(delays, losses, jitters, ["passive", "naive"], ["budget"], seeds)
    assert len(points) == n_runs, len(points)
    items = [(p, point_config(p, duration, (DEFAULT_SETPOINT,))) for p in points]
    results = {}
    cluster = LocalDaskCluster(tempfile.mkdtemp(prefix="dask-", dir=out_dir), nworkers=2)
    try:
        took = cluster.wait_for_workers(2, 60.0)
        print(f"dask cluster {cluster.address}: scheduler + 2 workers (1 thread each) up in {took:.1f} s")
        for name, executor in (("local", LocalPool(jobs)), ("dask", DaskCluster(cluster.address))):
            t0 = time.perf_counter()
            rows = run_sweep(items, progress=True, executor=executor)
            wall = time.perf_counter() - t0
            results[name] = rows
            where = f"local pool, {jobs} worker(s)" if name == "local" else "Dask cluster, 2 local workers"
            print(
                f"grid{n_runs} {name}: {len(rows)} runs of {duration:g} s on the {where}: wall {wall:.1f} s, "
                f"{len(rows) / wall:.2f} runs/s"
            )
    finally:
        cluster.stop()
    wall_clock = ("wall_s", "realtime_factor")
    same = [{k: v for k, v in r.items() if k not in wall_clock} for r in results["local"]] == [
        {k: v for k, v in r.items() if k not in wall_clock} for r in results["dask"]
    ]
    print(f"  rows identical on both (without {', '.join(wall_clock)}): {'yes' if same else 'NO'}")
    return same


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="the 8-run sweep and a 20-run executor comparison")
    ap.add_argument("--jobs", type=int, default=os.cpu_count(), help="workers (default os.cpu_count())")
    ap.add_argument("--out", default=None, help="keep results here (default a temporary directory)")
    ap.add_argument("--plots", action="store_true", help="also draw the PNGs (not timed)")
    args = ap.parse_args()
    if args.out is None:  # nothing to keep: a temporary directory, removed at the end
        with tempfile.TemporaryDirectory(prefix="wavehil-bench-sweep-") as tmp:
            return run(args, tmp)
    return run(args, args.out)


def run(args, out: str) -> int:
    print(f"cores: {os.cpu_count()}, jobs: {args.jobs}")
    wall8, rows8 = sweep("sweep8", [0, 500], [0, 0.2], [0], 25.0, args.jobs, out, args.plots)
    ok = all(r["stable"] for r in rows8 if r["controller"] == "passive") and not any(
        r["stable"] for r in rows8 if r["controller"] == "naive" and r["delay_ms"] == 500
    )
    print(
        f"  acceptance (< 120 s, passive all stable, naive@500 ms unstable): "
        f"{'met' if ok and wall8 < 120 else 'NOT met'}"
    )
    if not args.quick:
        delays = [0, 100, 200, 300, 400, 500, 600, 700, 850, 1000]
        wall200, _ = sweep("grid200", delays, [0, 0.1, 0.2, 0.3, 0.5], [0, 50], 30.0, args.jobs, out, args.plots)
        print(f"  goal (<= 300 s): {'met' if wall200 <= 300 else 'NOT met'}")
    same = executors(20 if args.quick else 1000, 2.0, args.jobs, out)
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())

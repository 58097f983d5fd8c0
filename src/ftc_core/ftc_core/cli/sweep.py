"""ftc-sweep: a Monte Carlo set at every point of a sweep of parameter-file constants, one table and plots.

The points (a grid, or random draws) come from a small YAML (docs/monte-carlo.md); at each, N fault-free
runs set P_th and N faulty runs with it give the detection delays and misses (ftc_core.analysis.sweep).
The points run on Dask distributed: a local cluster on this machine's cores by default, an existing one
with --scheduler, or in this process with --in-process. The same seeds give the same table wherever
it runs. A point whose loop diverges is a row with status 'diverged'.
"""

from __future__ import annotations

import csv
import io
import os
import sys
import time
from pathlib import Path

from ftc_core.cli.common import (
    ArgumentParser,
    add_force_option,
    false_alarm_rate_type,
    limits_are_one_line,
    load_or_exit,
    non_negative_int,
    output_directory,
    parse_range,
    positive_float,
    positive_int,
    refuse_existing_outputs,
    write_text_aside,
    yaml_file,
)
from ftc_core.cli.progress import ProgressBar
from ftc_core.graph.exit_codes import EXIT_BAD_INPUT
from ftc_core.parameters.schema import ParameterError
from ftc_core.recording.aside import written_aside

# The sweep's analysis module (numba), Dask and matplotlib are imported by the functions that use them, which
# run once the arguments are checked: a bad option is answered without loading them.


def run_in_process(params, points, mc, progress) -> list[dict]:
    from ftc_core.analysis import sweep

    rows = []
    for i, point in enumerate(points):
        rows.append(sweep.evaluate_point(params, point, i, mc))
        progress(i + 1, len(points))
    return rows


def evaluate_with_threads(params, point, index, mc, threads: int | None) -> dict:
    """A Dask task: one point, numba limited to `threads` in this worker thread (None: as configured)."""
    from ftc_core.analysis import sweep

    if threads is not None:
        import numba
        numba.set_num_threads(max(1, min(threads, numba.config.NUMBA_NUM_THREADS)))
    return sweep.evaluate_point(params, point, index, mc)


def run_on_dask(params, points, mc, progress, *, scheduler: str | None, workers: int) -> tuple[list[dict], str]:
    """The points as Dask tasks, on the scheduler at `scheduler` or a local cluster of `workers` processes
    of one thread each (numba also one thread there: the points, not the runs, share the cores)."""
    from dask.distributed import Client, LocalCluster, as_completed
    cluster = None
    if scheduler is None:
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                               dashboard_address=None)
        client = Client(cluster)
        threads = 1
        where = f"on a local Dask cluster of {workers} workers"
    else:
        client = Client(scheduler, timeout=30)
        client.wait_for_workers(1, timeout=60)
        threads = None
        where = f"on the Dask scheduler {scheduler} ({len(client.scheduler_info()['workers'])} workers)"
    try:
        futures = [client.submit(evaluate_with_threads, params, point, i, mc, threads,
                                 key=f"ftc-sweep-point-{i}-{os.getpid()}-{time.time_ns()}")
                   for i, point in enumerate(points)]
        rows, done = [None] * len(points), 0
        index = {f.key: i for i, f in enumerate(futures)}
        for future in as_completed(futures):
            rows[index[future.key]] = future.result()
            done += 1
            progress(done, len(points))
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return rows, where


def write_table(path: Path, rows: list[dict], columns: list[str], force: bool = False) -> None:
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=columns, extrasaction="ignore", lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: ("" if row.get(k) is None else row.get(k)) for k in columns})
    write_text_aside(path, buffer.getvalue(), replace=force)


def figure_paths(out: Path, keys: list[str]) -> dict[str, Path]:
    return {key: out / f"sweep_{key.replace('.', '_')}.png" for key in keys}


def plot_sweep(out: Path, rows: list[dict], keys: list[str], force: bool = False) -> list[Path]:
    """Per swept constant: median delay (bars 5-95 %) and the leave-one-out false-alarm rate against it;
    diverged points as red crosses on the delay axis."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    paths = []
    for key in keys:
        numeric = [r for r in rows if isinstance(r.get(key), (int, float))]
        if not numeric:
            continue
        fig = Figure(figsize=(8, 6), dpi=110, layout="constrained")
        FigureCanvasAgg(fig)
        top, bottom = fig.subplots(2, 1, sharex=True)
        ok = [r for r in numeric if r["status"] == "ok" and r["delay_median"] is not None]
        bad = [r for r in numeric if r["status"] != "ok"]
        if ok:
            x = [r[key] for r in ok]
            med = [r["delay_median"] for r in ok]
            top.errorbar(x, med, yerr=[[m - r["delay_p5"] for m, r in zip(med, ok)],
                                       [r["delay_p95"] - m for m, r in zip(med, ok)]], fmt="o", ms=4, capsize=3)
        if bad:
            top.plot([r[key] for r in bad], [0.0] * len(bad), "x", color="C3", ms=8, label="diverged / no result")
            top.legend(fontsize=8)
        rated = [r for r in numeric if r.get("loo_false_alarm_rate") is not None]
        if rated:
            x = [r[key] for r in rated]
            rate = [100 * r["loo_false_alarm_rate"] for r in rated]
            bottom.errorbar(x, rate, yerr=[[v - 100 * r["loo_false_alarm_ci_low"] for v, r in zip(rate, rated)],
                                           [100 * r["loo_false_alarm_ci_high"] - v for v, r in zip(rate, rated)]],
                            fmt="s", ms=4, capsize=3, color="C1")
        top.set_ylabel("detection delay [s]\n(median, 5-95 %)")
        bottom.set_ylabel("leave-one-out false alarms [%]\n(95 % Clopper-Pearson)")
        bottom.set_xlabel(key)
        for ax in (top, bottom):
            ax.grid(True, lw=0.4, alpha=0.5)
        top.set_title(f"ftc-sweep over {key} ({len(rows)} points)", fontsize=10)
        path = figure_paths(out, [key])[key]
        with written_aside(path, replace=force) as aside:
            fig.savefig(aside, format="png")
        paths.append(path)
    return paths


def print_best(rows: list[dict], keys: list[str], false_alarm_rate: float | None, count: int = 5) -> None:
    ok = [r for r in rows if r["status"] == "ok" and r["delay_median"] is not None]
    ok.sort(key=lambda r: (r["misses"], r["delay_median"]))
    rule = f"P_th for a false-alarm rate of {false_alarm_rate:g}" if false_alarm_rate is not None else "P_th = sup"
    print(f"  fastest points ({rule}; fewest misses, then the shortest median delay):")
    for r in ok[:count]:
        print(f"    point {r['point']:>3}: {', '.join(f'{k}={r[k]}' for k in keys)}: delay {r['delay_median']:.3f} s "
              f"[{r['delay_p5']:.3f}, {r['delay_p95']:.3f}], misses {r['misses']}, LOO false alarms "
              f"{r['loo_false_alarms']} ({100 * r['loo_false_alarm_ci_high']:.2f} % at most, 95 %)")
    diverged = [r for r in rows if r["status"] == "diverged"]
    for r in diverged:
        print(f"    point {r['point']:>3} diverged ({r['diverged_in']} runs, t = {r['diverged_at']:g} s): "
              f"{', '.join(f'{k}={r[k]}' for k in keys)}")


def parse_arguments(argv):
    ap = ArgumentParser(prog="ftc-sweep", description=__doc__.split("\n\n")[0])
    ap.add_argument("--params", required=True, type=yaml_file, help="ROS 2 parameter file")
    ap.add_argument("--sweep", required=True, type=yaml_file, help="the sweep spec (docs/monte-carlo.md)")
    ap.add_argument("--runs", type=positive_int, required=True, help="N per point: fault-free runs, and as many faulty")
    ap.add_argument("--seed", type=non_negative_int, default=1, help="seed of the runs' draws (default 1)")
    ap.add_argument("--duration", type=positive_float, help="run length [s] (default: the file's)")
    ap.add_argument("--fault-time-range", type=parse_range, metavar="LO,HI", help="fault time ~ U[LO, HI] [s]")
    ap.add_argument("--false-alarm-rate", type=false_alarm_rate_type, metavar="R",
                    help="P_th at each point for this rate: the (a+1)-th largest sup, a = floor(R N) (default: sup)")
    ap.add_argument("--batch-size", type=positive_int, default=64, help="runs simulated together (default 64)")
    where = ap.add_mutually_exclusive_group()
    where.add_argument("--scheduler", metavar="ADDRESS", help="an existing Dask scheduler, e.g. tcp://host:8786")
    where.add_argument("--workers", type=positive_int, help="local Dask cluster size (default: this machine's cores)")
    where.add_argument("--in-process", action="store_true", help="no Dask: the points one after another here")
    ap.add_argument("--out", type=output_directory, default="sweep", help="output directory (default ./sweep)")
    ap.add_argument("--no-plots", action="store_true")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    add_force_option(ap)
    return ap.parse_args(argv)


@limits_are_one_line("ftc-sweep")
def main(argv=None) -> int:
    args = parse_arguments(argv)
    from ftc_core.analysis import sweep

    params = load_or_exit(args.params, "ftc-sweep")
    duration = args.duration or params["plant_sim"]["duration"]
    try:
        mode, points = sweep.parse_spec(Path(args.sweep).read_text(), args.sweep)
        sweep.validate_points(params, points)
        last_fault = args.fault_time_range[1] if args.fault_time_range else params["plant_sim"]["fault_time"]
        if last_fault >= duration:
            raise ParameterError(f"the faults (at {last_fault:g} s at the latest) must come before the end of the "
                                 f"runs ({duration:g} s): give --fault-time-range or a longer --duration")
    except ParameterError as exc:
        print(f"ftc-sweep: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    mc = sweep.MonteCarloSet(runs=args.runs, seed=args.seed, duration=args.duration,
                             fault_time_range=args.fault_time_range, false_alarm_rate=args.false_alarm_rate,
                             batch_size=args.batch_size)
    keys = list(dict.fromkeys(k for p in points for k in p))
    out = Path(args.out)
    refuse_existing_outputs("ftc-sweep", out / "sweep.csv",
                            *(() if args.no_plots else figure_paths(out, keys).values()), force=args.force)
    print(f"ftc-sweep: {len(points)} points ({mode} over {', '.join(keys)}) x {args.runs} fault-free + "
          f"{args.runs} faulty runs of {args.params}, {duration:g} s, seed {args.seed}", flush=True)
    bar = ProgressBar("points", not args.quiet, unit="points")
    start = time.perf_counter()
    if args.in_process:
        rows, where = run_in_process(params, points, mc, bar), "in this process"
    else:
        try:
            rows, where = run_on_dask(params, points, mc, bar, scheduler=args.scheduler,
                                      workers=args.workers or os.cpu_count() or 1)
        except (OSError, TimeoutError) as exc:          # no scheduler there, or no worker joined it
            bar.done()
            print(f"ftc-sweep: error: Dask scheduler {args.scheduler}: {exc.__class__.__name__}: "
                  f"{' '.join(str(exc).split())}", file=sys.stderr)
            return EXIT_BAD_INPUT
    bar.done()
    wall = time.perf_counter() - start
    out.mkdir(parents=True, exist_ok=True)
    write_table(out / "sweep.csv", rows, sweep.table_columns(points), force=args.force)
    runs = 2 * args.runs * len(points)
    print(f"  {runs} runs {where} in {wall:.1f} s ({runs * duration / max(wall, 1e-9):,.0f} simulated s per s); "
          f"{sum(r['status'] == 'ok' for r in rows)} points ok, {sum(r['status'] == 'diverged' for r in rows)} diverged")
    print_best(rows, keys, args.false_alarm_rate)
    print(f"  table: {out / 'sweep.csv'}")
    if not args.no_plots:
        paths = plot_sweep(out, rows, keys, force=args.force)
        if paths:
            print(f"  plots: {', '.join(map(str, paths))}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""``flexmanip-replay``: replay bags through the estimator and compare with the measured contact force.

Usage::

    flexmanip-replay BAG [BAG ...] --params PARAMS.yaml [--params ...] [--jobs N]
                     [--json OUT.json] [--plot OUT.png] [--csv OUT.csv] [--out-bag DIR]
                     [--tare-window S] [--until S]
                     [--through-node [--rate R] [--node-exe EXE]]

A ``BAG`` is a rosbag2 folder (holds ``metadata.yaml``) or a single ``.mcap``/``.db3`` file;
a folder that is neither but holds bags (folders or files, one level down) stands for
those bags, sorted by name.

One bag: the table of that bag, ``--json`` writes its report (keys ``bag``, ``inputs``,
``estimates``, ``error.{x,y,z,norm}.{rmse,max_abs,p99_abs}``, ``seconds``, ...).

Several bags: each is replayed on its own (its own Estimator built from its params, as
alone: the same numbers), ``--jobs N`` of them at a time in N processes. ``--params`` is
given once (every bag) or once per ``BAG`` argument (a folder's bags share its params).
One summary table (a row per bag); ``--json`` writes ``{"bags": [<report of each bag, as
a one-bag run writes it>, ...], "summary": {...}}``, a bag that failed being ``{"bag",
"params", "failed": "<one line>", "exit_code"}``; ``--plot/--csv/--out-bag`` name a
directory that gets ``<bagname>.png`` / ``<bagname>.csv`` / ``<bagname>/`` per bag;
``--through-node`` takes one bag only.

Exit codes: 0 ok; 2 bag unreadable / truncated / empty / corrupt / missing an
input topic, or a bad params file (one line on stderr, never a traceback; with several
bags the others still run, the bad one's row says why, exit 2 at the end);
1 any other failure (one line; ``--traceback`` shows it); 130 interrupted (Ctrl-C).
"""

from __future__ import annotations

import argparse
import math
import signal
import sys
import time
import traceback
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from flexmanip_estimator.params import ParamError, load_params_file
from flexmanip_estimator.replay.bag import DEFAULT_MEASURED_TOPIC, DEFAULT_TRUTH_TOPIC, BagError, one_line

PROG = "flexmanip-replay"
EXIT_OK, EXIT_FAIL, EXIT_INPUT, EXIT_INTERRUPTED = 0, 1, 2, 130
BAG_SUFFIXES = (".mcap", ".db3")
OUTPUTS = ("plot", "csv", "out_bag")
_OUT_SUFFIX = {"plot": ".png", "csv": ".csv", "out_bag": ""}
Task = tuple[argparse.Namespace, Path, str, dict[str, str]]  # args, bag, params file, output paths


def build_parser() -> argparse.ArgumentParser:
    """The command line."""
    p = argparse.ArgumentParser(
        prog=PROG,
        description="Replay rosbag2 bags (mcap or sqlite3) through the contact-force Estimator the node runs, "
                    "and the naive rigid-body baseline, and compare with the measured contact wrench.",
        epilog="Tare: the bundled bags start hands-off with a constant input F/T bias; by default the replay "
               "calls Estimator.tare(0.5 s) at the first input wrench (as calling the node's ~/tare service "
               "at the start of a run) and scores the estimates after that window. Several bags: one summary "
               "table, --json {bags: [report, ...], summary}, --plot/--csv/--out-bag name a directory "
               "(one <bagname>.png etc. per bag). Exit 2: bad bag or params.")
    p.add_argument("bag", nargs="+", metavar="BAG",
                   help="rosbag2 folder or a single .mcap/.db3 file; a folder holding bags stands for them")
    p.add_argument("--params", required=True, action="append", metavar="PARAMS.yaml",
                   help="ROS 2 params file (/**: ros__parameters:); once for every bag or once per BAG argument")
    p.add_argument("--jobs", type=int, default=1, metavar="N",
                   help="several bags: replay N at a time in N processes (default 1)")
    p.add_argument("--json", metavar="OUT.json", help="write the report as JSON")
    p.add_argument("--plot", metavar="OUT.png", help="write Figs. 5-7 style plots (plus q and alpha)")
    p.add_argument("--csv", metavar="OUT.csv", help="write the estimates as CSV")
    p.add_argument("--out-bag", metavar="DIR", help="write a new bag holding the estimate topic")
    p.add_argument("--tare-window", type=float, default=0.5, metavar="S",
                   help="tare the input F/T over the first S seconds of input wrenches (0: no tare; default 0.5)")
    p.add_argument("--until", type=float, default=None, metavar="S",
                   help="replay only the first S seconds of the bag (log time)")
    p.add_argument("--no-baseline", action="store_true", help="do not run the naive rigid-body baseline")
    p.add_argument("--fit", action="store_true",
                   help="also run the per-sample marker fit baseline (flexmanip_estimator.baselines.fit)")
    p.add_argument("--baseline-source", choices=("pose", "twist"), default="pose",
                   help="naive baseline: differentiate the pose twice (default) or the twist's velocity once")
    p.add_argument("--baseline-window", type=float, default=0.1, metavar="S",
                   help="naive baseline: causal Savitzky-Golay window, s (default 0.1)")
    p.add_argument("--measured-topic", default=None, help=f"measured contact wrench (default {DEFAULT_MEASURED_TOPIC})")
    p.add_argument("--truth-topic", default=None, help=f"noise-free contact wrench (default {DEFAULT_TRUTH_TOPIC})")
    prog = p.add_mutually_exclusive_group()
    prog.add_argument("--progress", dest="progress", action="store_true", default=None, help="force a progress bar")
    prog.add_argument("--no-progress", dest="progress", action="store_false", help="no progress bar")
    p.add_argument("--quiet", action="store_true", help="do not print the table")
    p.add_argument("--traceback", action="store_true", help="show tracebacks of unexpected errors")
    n = p.add_argument_group("through the live node (one bag)")
    n.add_argument("--through-node", action="store_true",
                   help="also play the input topics over DDS to the real node, record its estimates and compare")
    n.add_argument("--rate", type=float, default=1.0, help="play R times faster than recorded (default 1)")
    n.add_argument("--node-exe", default=None,
                   help="node executable (default: python -m flexmanip_estimator.ros.node)")
    n.add_argument("--node-timeout", type=float, default=20.0, metavar="S",
                   help="seconds to wait for the node to start and be discovered (default 20)")
    return p


def is_bag(path: Path) -> bool:
    """A rosbag2 folder (``metadata.yaml`` in it) or a single ``.mcap``/``.db3`` file."""
    if path.is_dir():
        return (path / "metadata.yaml").is_file()
    return path.is_file() and path.suffix in BAG_SUFFIXES


def expand_bags(arg: str | Path) -> list[Path]:
    """The bags one ``BAG`` argument stands for.

    A bag stands for itself; a folder that is not a bag but holds bags (one level down)
    for those, sorted by name; anything else for itself (the replay then says what is wrong).
    """
    path = Path(arg)
    if path.is_dir() and not is_bag(path):
        inner = sorted(c for c in path.iterdir() if is_bag(c))
        if inner:
            return inner
    return [path]


def bag_name(path: Path) -> str:
    """The name of a bag's output files: the folder's name, or the file's name without suffix."""
    return path.stem if path.is_file() else path.name


def error_of(exc: BaseException, params_path: str) -> tuple[int, str]:
    """(exit code, one-line message) for an exception of a bag's replay."""
    if isinstance(exc, BagError):
        return EXIT_INPUT, str(exc)
    if isinstance(exc, ParamError):
        return EXIT_INPUT, f"bad params file {params_path}: {' '.join(str(exc).split())}"
    return EXIT_FAIL, one_line(exc)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit code."""
    args = build_parser().parse_args(argv)
    try:
        return _run(args)
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Exception as exc:
        code, msg = error_of(exc, args.params[0])
        if code == EXIT_FAIL and args.traceback:
            traceback.print_exc()
        print(f"{PROG}: error: {msg}", file=sys.stderr)
        return code


def _usage_error(msg: str) -> int:
    print(f"{PROG}: error: {msg}", file=sys.stderr)
    return EXIT_INPUT


def _run(args: argparse.Namespace) -> int:
    if len(args.params) not in (1, len(args.bag)):
        return _usage_error(f"--params given {len(args.params)} times for {len(args.bag)} BAG arguments: "
                            "give it once (every bag) or once per BAG argument")
    bags: list[tuple[Path, str]] = []  # (bag, its params file)
    for k, arg in enumerate(args.bag):
        pfile = args.params[k if len(args.params) > 1 else 0]
        bags.extend((b, pfile) for b in expand_bags(arg))
    if len(bags) == 1:
        bag, pfile = bags[0]
        if args.tare_window < 0:
            raise ParamError("--tare-window must be >= 0")
        if not args.rate > 0:
            return _usage_error("--rate must be > 0")
        outs = {k: getattr(args, k) for k in OUTPUTS}
        replay_bag(args, bag, pfile, outs, json_path=args.json, show=not args.quiet, progress=args.progress)
        return EXIT_OK
    return _run_many(args, bags)


def replay_bag(args: argparse.Namespace, bag: Path, params_path: str, outs: Mapping[str, str | None], *,
               json_path: str | None, show: bool, progress: bool | None) -> dict[str, Any]:
    """Replay one bag with its params file, write its outputs, return its report (the one-bag JSON).

    The one function behind a one-bag run and each bag of a several-bag run. Raises
    :class:`BagError` / :class:`ParamError` for a bad bag or params, other exceptions otherwise.
    ``progress`` is the ``--progress`` flag (``None``: a bar on a TTY for a long bag).
    """
    from flexmanip_estimator.replay import core
    from flexmanip_estimator.replay.progress import want_progress

    if not Path(params_path).is_file():
        raise ParamError(f"no such file {params_path}")
    params = load_params_file(params_path)
    from flexmanip_estimator.rig import RigParams

    RigParams.from_params(params)  # RigError (a ParamError) for an inadmissible rig
    bars: list[bool] = []

    def bar_for(info: core.BagInfo) -> bool:  # the progress decision, on the bag's duration (one open of the bag)
        bars.append(want_progress(progress, info.duration_s if args.until is None
                                  else min(args.until, info.duration_s)))
        return bars[0]

    try:
        data = core.run_replay(
            bag, params, params_path=str(params_path), tare_window_s=args.tare_window, until_s=args.until,
            baseline=not args.no_baseline,
            baseline_kw={"source": args.baseline_source, "window_s": args.baseline_window},
            measured_topic=args.measured_topic, truth_topic=args.truth_topic, progress=bar_for, fit=args.fit)
    except core.ReplayError as exc:
        msg = str(exc)
        if msg.startswith("bad params"):
            raise ParamError(msg) from None
        raise
    report = core.build_report(data)
    if args.through_node:
        from flexmanip_estimator.replay.through_node import run_through_node

        report["through_node"] = run_through_node(
            bag, params_path, params, data, rate=args.rate, node_exe=args.node_exe,
            tare_window_s=args.tare_window, until_s=args.until, measured_topic=args.measured_topic,
            truth_topic=args.truth_topic, timeout_s=args.node_timeout, progress=bool(bars and bars[0]))
    if show:
        print(core.format_table(report))
        if args.through_node:
            from flexmanip_estimator.replay.through_node import format_through_node

            print(format_through_node(report["through_node"]))
    from flexmanip_estimator.replay import outputs

    if json_path:
        outputs.write_json(json_path, report)
    if outs.get("csv"):
        outputs.write_csv(str(outs["csv"]), data)
    if outs.get("out_bag"):
        outputs.write_estimate_bag(str(outs["out_bag"]), data, str(params["topics.estimate"]),
                                   str(params["frames.world"]))
    if outs.get("plot"):
        from flexmanip_estimator.replay.plot import plot_replay

        plot_replay(str(outs["plot"]), data)
    return report


# ---------------------------------------------------------------- several bags


def _bag_task(args: argparse.Namespace, bag: Path, params_path: str, outs: Mapping[str, str | None],
              progress: bool | None) -> dict[str, Any]:
    """One bag of a several-bag run (in this process or a worker): never raises but for Ctrl-C."""
    t0 = time.monotonic()
    try:
        report = replay_bag(args, bag, params_path, outs, json_path=None, show=False, progress=progress)
        code, msg = EXIT_OK, ""
    except Exception as exc:
        code, msg = error_of(exc, params_path)
        if code == EXIT_FAIL and args.traceback:
            traceback.print_exc()
        report = {"bag": str(bag), "params": str(params_path), "failed": msg, "exit_code": code}
    return {"report": report, "exit_code": code, "message": msg, "task_seconds": time.monotonic() - t0}


def _worker_init() -> None:
    # Ctrl-C reaches the whole process group: the parent alone handles it (and ends the workers)
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _run_many(args: argparse.Namespace, bags: list[tuple[Path, str]]) -> int:
    if args.through_node:
        return _usage_error(f"--through-node replays one bag at a time ({len(bags)} bags given)")
    if args.jobs < 1:
        return _usage_error("--jobs must be >= 1")
    if args.tare_window < 0:
        return _usage_error("--tare-window must be >= 0")
    dirs = {k: Path(getattr(args, k)) for k in OUTPUTS if getattr(args, k)}
    for k, d in dirs.items():
        if d.exists() and not d.is_dir():
            return _usage_error(f"--{k.replace('_', '-')} {d}: with several bags it names a directory")
    names = _unique_names([bag_name(b) for b, _ in bags])
    for d in dirs.values():
        d.mkdir(parents=True, exist_ok=True)
    tasks: list[Task] = [(args, bag, pfile, {k: str(d / f"{name}{_OUT_SUFFIX[k]}") for k, d in dirs.items()})
                         for (bag, pfile), name in zip(bags, names, strict=True)]
    n_proc = min(args.jobs, len(tasks))
    from flexmanip_estimator.replay.progress import want_progress

    tell = want_progress(args.progress, math.inf)  # a line per finished bag on stderr
    t0 = time.monotonic()
    results: list[dict[str, Any] | None] = [None] * len(tasks)

    said = [0]  # the bags said so far: in the order given (the workers take the longest first)

    def done(i: int, res: dict[str, Any]) -> None:
        results[i] = res
        while said[0] < len(tasks) and (r := results[said[0]]) is not None:
            said[0] += 1
            if r["exit_code"]:
                print(f"{PROG}: error: {r['message']}", file=sys.stderr, flush=True)
            elif tell:
                print(f"{PROG}: [{said[0]}/{len(tasks)}] {r['report']['bag']} ({r['task_seconds']:.1f} s)",
                      file=sys.stderr, flush=True)

    if n_proc == 1:
        for i, t in enumerate(tasks):
            done(i, _bag_task(*t, args.progress))
    else:
        _run_pool(tasks, n_proc, done)
    wall = time.monotonic() - t0
    res = [r for r in results if r is not None]
    rc = max(r["exit_code"] for r in res)
    summary = _summary(res, n_proc, wall, rc)
    if not args.quiet:
        print(format_summary(summary))
    if args.json:
        from flexmanip_estimator.replay import outputs

        outputs.write_json(args.json, {"bags": [r["report"] for r in res], "summary": summary})
    return rc


def _run_pool(tasks: list[Task], n_proc: int, done: Callable[[int, dict[str, Any]], None]) -> None:
    from concurrent.futures import ProcessPoolExecutor, as_completed

    from flexmanip_estimator.estimation.kernel.jit import load_info

    # the kernels once, here: the workers inherit them (fork) or load them from the cache this fills,
    # instead of each compiling them (about a minute of CPU) when the cache is cold
    load_info()
    _preload(tasks)
    ex = ProcessPoolExecutor(max_workers=n_proc, initializer=_worker_init)
    try:
        # the longest bags first: a long bag started last would leave the other workers idle at the end
        order = sorted(range(len(tasks)), key=lambda i: -_bag_bytes(tasks[i][1]))
        futs = {ex.submit(_bag_task, *tasks[i], False): i for i in order}
        for f in as_completed(futs):
            done(futs[f], f.result())
    except BaseException:
        # Ctrl-C (or a broken pool): drop what has not started, end the workers, no traceback from them
        for p in list(getattr(ex, "_processes", {}).values()):
            if p.is_alive():
                p.terminate()
        ex.shutdown(wait=True, cancel_futures=True)
        raise
    ex.shutdown(wait=True)


def _preload(tasks: list[Task]) -> None:
    """Import here what every bag's replay imports, so that forked workers start with it loaded.

    The replay and report modules, rosbags and its Jazzy typestore, the estimator (its first build makes
    the model: ~0.3 s once per process), matplotlib with ``--plot``. Anything that fails is left to the
    bag's own task (which then reports it as before).
    """
    try:
        from rosbags.typesys import Stores, get_typestore

        from flexmanip_estimator.replay import core, outputs  # noqa: F401
        from flexmanip_estimator.rig import RigParams

        get_typestore(Stores.ROS2_JAZZY)
        params = load_params_file(tasks[0][2])
        core.make_estimator(RigParams.from_params(params), params)
        if getattr(tasks[0][0], "plot", None):
            import matplotlib

            from flexmanip_estimator.replay import plot  # noqa: F401

            matplotlib.use("Agg")
            import matplotlib.pyplot
    except Exception:  # a preload only: the bag's own task says what is wrong
        pass


def _bag_bytes(path: Path) -> int:
    """Size of a bag on disk (a folder's files), 0 if unreadable: the scheduling order of a several-bag run."""
    try:
        return path.stat().st_size if path.is_file() else sum(f.stat().st_size for f in path.iterdir() if f.is_file())
    except OSError:
        return 0


def _unique_names(names: list[str]) -> list[str]:
    """Output-file names: ``_2``, ``_3``, ... appended to a name already taken."""
    out: list[str] = []
    taken: set[str] = set()
    for n in names:
        name, k = n, 1
        while name in taken:
            k += 1
            name = f"{n}_{k}"
        taken.add(name)
        out.append(name)
    return out


def _rmse(err: Mapping[str, Any] | None) -> dict[str, float] | None:
    return None if not err else {ax: err[ax]["rmse"] for ax in ("x", "y", "z")}


def _summary(results: list[dict[str, Any]], jobs: int, wall: float, rc: int) -> dict[str, Any]:
    rows = []
    for r in results:
        rep = r["report"]
        ok = not r["exit_code"]
        rows.append({
            "bag": rep["bag"], "params": rep["params"],
            "inputs": rep.get("inputs"), "estimates": rep.get("estimates"),
            "rmse": _rmse(rep.get("error")) if ok else None,
            "rmse_truth": _rmse(rep.get("error_truth")) if ok else None,
            "seconds": rep.get("seconds"), "wall_seconds": r["task_seconds"],
            "status": "ok" if ok else f"error: {r['message']}",
        })
    n_ok = sum(not r["exit_code"] for r in results)
    return {"bags": len(results), "ok": n_ok, "failed": len(results) - n_ok, "jobs": jobs,
            "inputs": sum(r["inputs"] or 0 for r in rows), "estimates": sum(r["estimates"] or 0 for r in rows),
            "wall_seconds": wall, "exit_code": rc, "rows": rows}


def format_summary(summary: Mapping[str, Any]) -> str:
    """The several-bag table: a row per bag (RMSE in N, per axis, against measured and truth)."""
    rows = summary["rows"]
    w = max([3] + [len(r["bag"]) for r in rows])

    def xyz(e: Mapping[str, float] | None) -> str:
        return f"{e['x']:7.4f} {e['y']:7.4f} {e['z']:7.4f}" if e else f"{'-':>7} {'-':>7} {'-':>7}"

    def num(v: Any, fmt: str) -> str:
        return "-" if v is None else format(v, fmt)

    lines = [f"{'bag':<{w}} {'inputs':>7} {'estim.':>7}  {'RMSE vs measured x y z N':<23}  "
             f"{'RMSE vs truth x y z N':<23} {'bag s':>6} {'wall s':>6}  status"]
    for r in rows:
        lines.append(f"{r['bag']:<{w}} {num(r['inputs'], 'd'):>7} {num(r['estimates'], 'd'):>7}  "
                     f"{xyz(r['rmse'])}  {xyz(r['rmse_truth'])} {num(r['seconds'], '.2f'):>6} "
                     f"{r['wall_seconds']:6.1f}  {r['status']}")
    lines.append(f"{summary['bags']} bags: {summary['ok']} ok, {summary['failed']} failed; "
                 f"{summary['jobs']} job{'s' if summary['jobs'] > 1 else ''}, {summary['wall_seconds']:.1f} s")
    return "\n".join(lines)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

"""``flexmanip-replay``: replay a bag through the estimator and compare with the measured contact force.

Usage::

    flexmanip-replay BAG --params PARAMS.yaml [--json OUT.json] [--plot OUT.png]
                     [--csv OUT.csv] [--out-bag DIR] [--tare-window S] [--until S]
                     [--through-node [--rate R] [--node-exe EXE]]

Exit codes: 0 ok; 2 bag unreadable / truncated / empty / corrupt / missing an
input topic, or a bad params file (one line on stderr, never a traceback);
1 any other failure (one line; ``--traceback`` shows it).
"""

from __future__ import annotations

import argparse
import sys
import traceback
from collections.abc import Sequence
from pathlib import Path

from flexmanip_estimator.params import ParamError, load_params_file
from flexmanip_estimator.replay.bag import DEFAULT_MEASURED_TOPIC, DEFAULT_TRUTH_TOPIC, BagError, one_line

PROG = "flexmanip-replay"
EXIT_OK, EXIT_FAIL, EXIT_INPUT = 0, 1, 2


def build_parser() -> argparse.ArgumentParser:
    """The command line."""
    p = argparse.ArgumentParser(
        prog=PROG,
        description="Replay a rosbag2 bag (mcap or sqlite3) through the contact-force Estimator the node runs, "
                    "and the naive rigid-body baseline, and compare with the measured contact wrench.",
        epilog="Tare: the bundled bags start hands-off with a constant input F/T bias; by default the replay "
               "calls Estimator.tare(0.5 s) at the first input wrench (as calling the node's ~/tare service "
               "at the start of a run) and scores the estimates after that window. Exit 2: bad bag or params.")
    p.add_argument("bag", help="rosbag2 folder (or a single .mcap/.db3 file)")
    p.add_argument("--params", required=True, help="ROS 2 params file (/**: ros__parameters:)")
    p.add_argument("--json", metavar="OUT.json", help="write the report as JSON")
    p.add_argument("--plot", metavar="OUT.png", help="write Figs. 5-7 style plots (plus q and alpha)")
    p.add_argument("--csv", metavar="OUT.csv", help="write the estimates as CSV")
    p.add_argument("--out-bag", metavar="DIR", help="write a new bag holding the estimate topic")
    p.add_argument("--tare-window", type=float, default=0.5, metavar="S",
                   help="tare the input F/T over the first S seconds of input wrenches (0: no tare; default 0.5)")
    p.add_argument("--until", type=float, default=None, metavar="S",
                   help="replay only the first S seconds of the bag (log time)")
    p.add_argument("--no-baseline", action="store_true", help="do not run the naive rigid-body baseline")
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
    n = p.add_argument_group("through the live node")
    n.add_argument("--through-node", action="store_true",
                   help="also play the input topics over DDS to the real node, record its estimates and compare")
    n.add_argument("--rate", type=float, default=1.0, help="play R times faster than recorded (default 1)")
    n.add_argument("--node-exe", default=None,
                   help="node executable (default: python -m flexmanip_estimator.ros.node)")
    n.add_argument("--node-timeout", type=float, default=20.0, metavar="S",
                   help="seconds to wait for the node to start and be discovered (default 20)")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit code."""
    args = build_parser().parse_args(argv)
    try:
        return _run(args)
    except BagError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except ParamError as exc:
        print(f"{PROG}: error: bad params file {args.params}: {' '.join(str(exc).split())}", file=sys.stderr)
        return EXIT_INPUT
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:
        if args.traceback:
            traceback.print_exc()
        print(f"{PROG}: error: {one_line(exc)}", file=sys.stderr)
        return EXIT_FAIL


def _run(args: argparse.Namespace) -> int:
    from flexmanip_estimator.replay import core
    from flexmanip_estimator.replay.progress import want_progress

    if args.tare_window < 0:
        raise ParamError("--tare-window must be >= 0")
    if not args.rate > 0:
        print(f"{PROG}: error: --rate must be > 0", file=sys.stderr)
        return EXIT_INPUT
    if not Path(args.params).is_file():
        raise ParamError(f"no such file {args.params}")
    params = load_params_file(args.params)
    from flexmanip_estimator.rig import RigParams

    RigParams.from_params(params)  # RigError (a ParamError) for an inadmissible rig
    bag = Path(args.bag)
    # duration for the progress decision: cheap look at the bag first
    with core.BagReader(bag, core.role_topics(params, args.measured_topic, args.truth_topic)) as r:
        info = r.info()
    progress = want_progress(args.progress, info.duration_s if args.until is None else min(args.until,
                                                                                            info.duration_s))
    try:
        data = core.run_replay(
            bag, params, params_path=str(args.params), tare_window_s=args.tare_window, until_s=args.until,
            baseline=not args.no_baseline,
            baseline_kw={"source": args.baseline_source, "window_s": args.baseline_window},
            measured_topic=args.measured_topic, truth_topic=args.truth_topic, progress=progress)
    except core.ReplayError as exc:
        msg = str(exc)
        if msg.startswith("bad params"):
            raise ParamError(msg) from None
        raise
    report = core.build_report(data)
    if args.through_node:
        from flexmanip_estimator.replay.through_node import run_through_node

        report["through_node"] = run_through_node(
            bag, args.params, params, data, rate=args.rate, node_exe=args.node_exe,
            tare_window_s=args.tare_window, until_s=args.until, measured_topic=args.measured_topic,
            truth_topic=args.truth_topic, timeout_s=args.node_timeout, progress=progress)
    if not args.quiet:
        print(core.format_table(report))
        if args.through_node:
            from flexmanip_estimator.replay.through_node import format_through_node

            print(format_through_node(report["through_node"]))
    from flexmanip_estimator.replay import outputs

    if args.json:
        outputs.write_json(args.json, report)
    if args.csv:
        outputs.write_csv(args.csv, data)
    if args.out_bag:
        outputs.write_estimate_bag(args.out_bag, data, str(params["topics.estimate"]), str(params["frames.world"]))
    if args.plot:
        from flexmanip_estimator.replay.plot import plot_replay

        plot_replay(args.plot, data)
    return EXIT_OK


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

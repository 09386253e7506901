"""``make bench``: every benchmark in one run; a table on stdout, out/bench.json (the run before kept in it).

1. core:    Estimator per F/T sample, the current code vs the reference commit 400a2ad (pure Python)
            alternating in subprocesses on the same streams (bench_core.py); the model's solve from
            bench/bench_model.py; baseline numpy's 11x11 solve.
2. live:    the node vs the pass-through floors at 1/2/5 kHz and a 250 Hz-step rate sweep (bench_live.py);
            the floors of the targets: the four-input pass-through with the node's executor (ptm_single) and
            the node's own raw I/O without the estimator (ptr_single); 1 kHz again beside one busy process.
3. replay:  offline replay of the largest bag vs rosbags read+deserialize, the whole command and make demo's
            replay vs rosbags reading every message, 4 bags with --jobs 1 vs --jobs 2 (bench_replay.py).
4. startup: the node from process start to its "ready" log line, warm and cold numba cache; RSS
            (bench_startup.py).

Every number that is compared is a ratio against a baseline measured in the same run.
``--quick`` shortens the live windows (for development). ``--skip core,replay,live,startup,cold`` skips parts
(``cold``: only the cold start-up, a minute of compilation).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

import common

# Targets of issue 19, each against a baseline of the same run: the reference estimator (commit 400a2ad) in
# process; live the four-input pass-through with the node's executor (ptm_<executor>) and the node's raw I/O
# without estimating (ptr_single); rosbags reading the same bag offline, one bag after the other.
T_CORE_RATIO = 0.2
T_CPU_RATIO = 1.0
T_CPU_RAW_RATIO = 1.2
T_P50_RATIO, T_P50_SLACK_US = 1.3, 50.0
T_P99_RATIO = 1.5
T_LOADED_P50_RATIO = 2.0
T_LADDER_FRACTION = 0.7
T_COMMAND_RATIO = 0.3
T_DEMO_RATIO = 0.2
T_MULTI_SPEEDUP = 1.6
T_START_WARM_S = 3.0
T_START_COLD_S = 60.0
RAW = "ptr_single"
PUB_OK = 0.97   # the publisher "achieves" a rate when it publishes >= 97 % of it


def _f(x: Any, fmt: str = ".0f") -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    return format(x, fmt)


def _seg(live: dict[str, Any], target: str, rate: float, kind: str = "standard") -> dict[str, Any] | None:
    """The segments of one target and rate, repeats merged: counts summed, latency percentiles and rates
    the median over the repeats, max the max. ``kind``: ``standard`` (the standard-rate repeats), ``ladder``
    (every segment at that rate without a busy process: standard or sweep, retries included), ``busy1``
    (beside one busy process)."""
    def pick(s: dict[str, Any]) -> bool:
        if kind == "standard":
            return bool(s.get("standard"))
        if kind == "ladder":
            return not s.get("load")
        return s.get("load") == kind

    segs = [s for s in live.get("segments", []) if s["target"] == target and s["rate"] == rate and pick(s)]
    if not segs:
        return None

    def med(xs: list[float]) -> float:
        xs = sorted(x for x in xs if x is not None and math.isfinite(x))
        return xs[len(xs) // 2] if len(xs) % 2 else (0.5 * (xs[len(xs) // 2 - 1] + xs[len(xs) // 2]) if xs
                                                     else float("nan"))

    out = dict(segs[0])
    out["repeats"] = len(segs)
    for k in ("published", "missing", "estimates"):
        out[k] = sum(s[k] for s in segs)
    for k in ("publisher_rate", "estimate_rate", "node_cpu_pct", "publisher_cpu_pct"):
        out[k] = med([s[k] for s in segs])
    out["latency_us"] = {q: med([s["latency_us"][q] for s in segs]) for q in ("p50", "p90", "p99")}
    out["latency_us"]["max"] = max((s["latency_us"]["max"] for s in segs), default=float("nan"))
    out["publisher_lag_us"] = {"p99": med([s["publisher_lag_us"]["p99"] for s in segs])}
    out["mean_force_z"] = med([s.get("mean_force_z", float("nan")) for s in segs])
    return out


def highest_no_miss(live: dict[str, Any], target: str, fails_to_stop: int = 2,
                    tolerance: float = 0.0) -> float | None:
    """Highest ladder rate at which one of its runs missed <= tolerance * published (with the
    publisher at the rate), scanning upwards until ``fails_to_stop`` failing rates in a row."""
    by_rate: dict[float, list[dict[str, Any]]] = {}
    for s in live.get("segments", []):
        if s["target"] == target and not s.get("load"):  # not the segments beside a busy process
            by_rate.setdefault(s["rate"], []).append(s)
    best, fails = None, 0
    for rate in sorted(by_rate):
        ok = any(s["missing"] <= tolerance * s["published"] and s["publisher_rate"] >= PUB_OK * s["rate"]
                 for s in by_rate[rate])
        if ok:
            best, fails = rate, 0
        else:
            fails += 1
            if fails >= fails_to_stop:
                break
    return best


def _fl(xs: Any) -> str:
    """A list of seconds as '1.2, 3.4' ('-' if absent)."""
    return ", ".join(f"{x:.1f}" for x in xs) if xs else "-"


def _ratio(a: Any, b: Any) -> float:
    try:
        return float(a) / float(b)
    except (TypeError, ValueError, ZeroDivisionError):
        return float("nan")


def _verdict(ok: bool | None) -> str:
    return "n/a" if ok is None else ("PASS" if ok else "FAIL")


def table(res: dict[str, Any]) -> str:
    L: list[str] = []
    m = res["machine"]
    L.append(f"machine: {m.get('host', '?')}: {m['cpu']}, {m['cores']} cores, Python {m['python']}, "
             f"rclpy {m['rclpy']}, {m['rmw']}, numpy {m['numpy']}; load average at start "
             f"{', '.join(f'{x:.2f}' for x in m['loadavg_start'])}"
             + (f", at the end {', '.join(f'{x:.2f}' for x in m['loadavg_end'])}" if m.get("loadavg_end") else "")
             + f"; ROS_DOMAIN_ID {res['ros_domain_id']}" + ("; --quick" if res.get("quick") else ""))
    # ---------------------------------------------------------------- core
    core = res.get("core")
    if core:
        base = core["linalg_11x11_us"]["p50"]
        L += ["", "1. pure core, per sample (µs); baseline np.linalg.solve 11x11 p50 = "
              f"{base:.2f} µs", f"{'path':58s} {'p50':>8s} {'p99':>8s} {'p50/base':>9s}"]
        for key in ("bag", "rest"):
            c = core.get(key)
            if not c:
                continue
            label = f"bag {c['bag']} {c['seconds']:g} s" if key == "bag" else f"rest {c['seconds']:g} s"
            w, mo = c["on_wrench_us"], c["mocap_call_us"]
            L.append(f"{'Estimator.on_wrench (update+solve), ' + label:58s} {w['p50']:8.1f} {w['p99']:8.1f} "
                     f"{w['p50'] / base:9.1f}")
            L.append(f"{'Estimator.on_pose/twist/markers, ' + label:58s} {mo['p50']:8.1f} {mo['p99']:8.1f} "
                     f"{mo['p50'] / base:9.1f}")
            L.append(f"{'  all Estimator calls per F/T sample (mean), ' + label:58s} {c['total_per_wrench_us']:8.1f} "
                     f"{'':8s} {c['total_per_wrench_us'] / base:9.1f}   ({c['estimates']}/{c['wrenches']} estimates)")
        vs = core.get("vs_reference") or {}
        if vs:
            L += ["", f"   vs the reference estimator (commit {vs['reference_commit']}, pure Python), same pickled "
                  f"streams, {vs['repeats']} alternations in subprocesses ({' '.join(vs['order'])}), best run each; "
                  "µs per F/T sample = all Estimator calls / wrenches",
                  f"   {'stream':28s} {'current':>9s} {'reference':>9s} {'ratio':>6s}   all runs current | reference"
                  "   [process CPU per F/T sample: current / reference = ratio]"]
            for key in ("bag", "rest"):
                v = vs.get(key)
                if not v:
                    continue
                label = f"bag {v['current'].get('bag', '?')} {v['current']['seconds']:g} s" if key == "bag" \
                    else f"rest {v['current']['seconds']:g} s"
                L.append(f"   {label:28s} {v['current']['total_per_wrench_us']:9.1f} "
                         f"{v['reference']['total_per_wrench_us']:9.1f} {v['ratio']:6.3f}   "
                         f"{' '.join(f'{x:.0f}' for x in v['all_current_us'])} | "
                         f"{' '.join(f'{x:.0f}' for x in v['all_reference_us'])}"
                         + (f"   [{v['current']['cpu_per_wrench_us']:.0f} / {v['reference']['cpu_per_wrench_us']:.0f}"
                            f" = {_ratio(v['current']['cpu_per_wrench_us'], v['reference']['cpu_per_wrench_us']):.3f}]"
                            if "cpu_per_wrench_us" in v["current"] else "")
                         + ("" if v.get("same_estimates") else "   <- estimate counts differ"))
            L += ["", "   per-message budget, µs per call (p50 / p99 / mean), current | reference:"]
            for key in ("bag", "rest"):
                v = vs.get(key)
                if not v or "per_call_us" not in v["current"]:
                    continue
                for kind in ("pose", "twist", "markers", "wrench"):
                    c, r = v["current"]["per_call_us"][kind], v["reference"].get("per_call_us", {}).get(kind)
                    rt = f"{r['p50']:7.1f} {r['p99']:8.1f} {r['mean']:7.1f}" if r else "-"
                    L.append(f"   {key:5s} {kind:8s} n={c['n']:<6d} {c['p50']:7.1f} {c['p99']:8.1f} {c['mean']:7.1f}"
                             f"  | {rt}")
        mb = core.get("model", {})
        if "rows" in mb:
            for name, r in mb["rows"].items():
                L.append(f"{'bench_model: ' + name:58s} {r['p50']:8.2f} {r['p99']:8.2f} {r['vs_linalg']:9.2f}")
        elif mb:
            L.append(f"bench_model: {mb.get('error')}")
    cb = res.get("callbacks")
    if cb and "error" not in cb:
        d = cb["deserialize_wrench_us"]["p50"]
        L += ["", f"   the node's own callbacks in-process (no executor); baseline rclpy deserialize of one "
              f"WrenchStamped p50 = {d:.1f} µs", f"{'callback':58s} {'p50':>8s} {'p99':>8s} {'p50/deser':>9s}"]
        wh = cb.get("wrench_handler", "_on_wrench")
        for key, label in (("on_wrench_us", f"node.{wh} (CDR bytes: read, estimate, publish)"),
                           ("mocap_callback_us", "node._on_pose/_on_twist/_on_markers"),
                           ("publish_wrench_us", "publish one WrenchStamped (the pass-through's work)"),
                           ("publish_raw_wrench_us", "  vs publish its pre-serialized bytes (the node)"),
                           ("deserialize_wrench_us", "deserialize one WrenchStamped"),
                           ("struct_parse_wrench_us", "  vs cdr.wrench of its bytes (raw=True, the node)")):
            r = cb.get(key)
            if r is None:
                continue
            L.append(f"{label:58s} {r['p50']:8.1f} {r['p99']:8.1f} {r['p50'] / d:9.1f}")
        for k, r in cb.get("deserialize_mocap_us", {}).items():
            L.append(f"{'deserialize one ' + k + ' message':58s} {r['p50']:8.1f} {r['p99']:8.1f} {r['p50'] / d:9.1f}")
    elif cb:
        L.append(f"   node callbacks: {cb['error']}")
    # ---------------------------------------------------------------- live
    live = res.get("live")
    if live:
        node_ex = live.get("node_executor") or "single"
        floor = f"pt_{node_ex}"
        L += ["", f"2. live, wrench-published -> estimate-received (µs, DDS receive stamps); the node's executor: "
              f"{node_ex}, so its floor is {floor}; niceness {live.get('nice', 0)}; each standard rate "
              f"{max((s.get('rep', 0) for s in live.get('segments', [])), default=0) + 1}x interleaved "
              "(counts summed, percentiles the median of the repeats); λz = mean estimated force z (at rest about "
              f"{_f(live.get('expected_force_z'), '.2f')} N; the pass-through echoes the zero input wrench)",
              f"{'target':12s} {'rate':>6s} {'pub/s':>7s} {'est/s':>7s} {'missing':>8s} {'p50':>7s} {'p99':>7s} "
              f"{'max':>7s} {'cpu %':>6s} {'cpu µs/est':>10s} {'pubcpu%':>7s} {'pub lag p99':>11s} {'λz N':>6s}"]
        names = list(live.get("targets", {}))
        for rate in sorted({s["rate"] for s in live.get("segments", []) if s.get("standard")}):
            for n in names:
                s = _seg(live, n, rate)
                if s is None:
                    continue
                lat = s["latency_us"]
                flag = "" if s["publisher_rate"] >= PUB_OK * rate else "  <- publisher short of the rate"
                L.append(f"{n:12s} {rate:6.0f} {s['publisher_rate']:7.0f} {s['estimate_rate']:7.0f} "
                         f"{s['missing']:8d} {_f(lat['p50']):>7s} {_f(lat['p99']):>7s} {_f(lat['max']):>7s} "
                         f"{_f(s['node_cpu_pct'], '.1f'):>6s} "
                         f"{_f(_ratio(s['node_cpu_pct'] * 1e4, s['estimate_rate'])):>10s} "
                         f"{_f(s['publisher_cpu_pct'], '.1f'):>7s} "
                         f"{_f(s['publisher_lag_us']['p99']):>11s} {_f(s.get('mean_force_z'), '.2f'):>6s}{flag}")
        L += ["", "   ratios node / pass-through (same executor, same run):",
              f"   {'pair':24s} {'rate':>6s} {'p50':>6s} {'p99':>6s} {'cpu':>6s} {'missing node/pt':>16s}"]
        pairs = [("node", floor), ("node", "pt_single"), ("node_events", "pt_events"),
                 ("node", f"ptm_{node_ex}"), ("node", RAW), (RAW, f"ptm_{node_ex}"), ("node_events", "ptm_events"),
                 ("node_events", "node"), ("pt_events", "pt_single"), ("ptm_events", "ptm_single")]
        for a, b in dict.fromkeys(pairs):
            for rate in (1000.0, 2000.0, 5000.0):
                sa, sb = _seg(live, a, rate), _seg(live, b, rate)
                if sa is None or sb is None:
                    continue
                L.append(f"   {a + ' / ' + b:24s} {rate:6.0f} "
                         f"{_f(_ratio(sa['latency_us']['p50'], sb['latency_us']['p50']), '.2f'):>6s} "
                         f"{_f(_ratio(sa['latency_us']['p99'], sb['latency_us']['p99']), '.2f'):>6s} "
                         f"{_f(_ratio(sa['node_cpu_pct'], sb['node_cpu_pct']), '.2f'):>6s} "
                         f"{sa['missing']:>8d}/{sb['missing']:<7d}")
        busy = [s for s in live.get("segments", []) if s.get("load") == "busy1"]
        if busy:
            L += ["", "   beside one busy process (python3 -c 'while True: pass', started and killed by the bench), "
                  "1 kHz, interleaved:",
                  f"   {'target':12s} {'rep':>3s} {'pub/s':>7s} {'missing':>8s} {'p50':>7s} {'p99':>7s} {'max':>7s} "
                  f"{'cpu %':>6s} {'cpu µs/est':>10s}"]
            for sg in sorted(busy, key=lambda x: (x["rep"], x["target"])):
                lat = sg["latency_us"]
                L.append(f"   {sg['target']:12s} {sg['rep']:3d} {sg['publisher_rate']:7.0f} {sg['missing']:8d} "
                         f"{_f(lat['p50']):>7s} {_f(lat['p99']):>7s} {_f(lat['max']):>7s} "
                         f"{_f(sg['node_cpu_pct'], '.1f'):>6s} "
                         f"{_f(_ratio(sg['node_cpu_pct'] * 1e4, sg['estimate_rate'])):>10s}")
        lad = ladder_check(live)
        if lad:
            L += ["", f"   ladder: node p50 vs ptm_{node_ex} p50 at every rate <= {T_LADDER_FRACTION} x its highest "
                  f"loss-free rate ({_f(lad['limit'])} Hz); value (p50_node - 50 µs) / p50_pt:"]
            for r in lad["rates"]:
                L.append(f"   {r['rate']:6.0f} Hz  node {_f(r['node_p50']):>7s}  pt {_f(r['pt_p50']):>7s} µs  "
                         f"{_f(r['value'], '.2f'):>6s}"
                         + ("" if r["node_p50"] is not None else "  (node not run here)"))
        rss = live.get("rss_kib") or {}
        if rss:
            L.append("   VmRSS at the end of the live run (MiB): "
                     + ", ".join(f"{n} {v / 1024:.0f}" for n, v in rss.items() if v))
        L += ["", "   sweep: highest rate at which a run missed nothing (and <= 0.1 %); a failing rate is run twice; "
              "ladder "
              + "/".join(f"{r / 1000:g}" for r in sorted({s['rate'] for s in live.get('segments', [])})) + " kHz"]
        hn = {n: highest_no_miss(live, n) for n in names}
        ht = {n: highest_no_miss(live, n, tolerance=1e-3) for n in names}
        for n in names:
            L.append(f"   {n:12s} {_f(hn[n]):>6s} Hz   ({_f(ht[n]):>6s} Hz)")
        for a, b in dict.fromkeys([("node", floor), ("node_events", "pt_events"), ("node", f"ptm_{node_ex}"),
                                   ("node_events", "ptm_events"), ("pt_events", "pt_single"),
                                   ("ptm_events", "ptm_single"), ("node_events", "node")]):
            if a in hn and b in hn:
                L.append(f"   {a + ' / ' + b:24s} no-miss ratio {_f(_ratio(hn[a], hn[b]), '.2f')} "
                         f"(<=0.1 %: {_f(_ratio(ht[a], ht[b]), '.2f')})")
        for note in live.get("notes", []):
            L.append(f"   note: {note}")
    # ---------------------------------------------------------------- replay
    rp = res.get("replay")
    if rp:
        L += ["", f"3. offline replay of the largest bag ({rp.get('bag')})"]
        if "error" in rp:
            L.append(f"   {rp['error']}")
        else:
            L.append(f"   rosbags read + deserialize only: {rp['read_only_samples_per_s']:9.0f} samples/s "
                     f"({rp['messages']} messages, {rp['wrenches']} wrenches, best of {rp['read_only_s']})")
            L.append(f"   run_replay (estimator path):     {rp['replay_samples_per_s']:9.0f} samples/s "
                     f"({rp['estimates']}/{rp['inputs']} estimates); ratio {rp['ratio']:.2f}; "
                     f"estimator adds {rp['estimator_us_per_sample']:.0f} µs/sample")
            for label, key in (("whole command", "whole_command"), ("make demo's replay", "demo")):
                c = rp.get(key)  # the same record (bench_replay._alternating)
                if c and "error" not in c:
                    L.append(f"   {label} ({c['command']}): {c['command_wrenches_per_s']:.0f} wrenches/s, best of "
                             f"{', '.join(f'{x:.2f}' for x in c['command_s'])} s (CPU "
                             f"{', '.join(f'{x:.1f}' for x in c.get('command_cpu_s', []))} s); "
                             f"rosbags reading every message "
                             f"({c['messages_all_topics']}) {c['read_all_wrenches_per_s']:.0f} wrenches/s; "
                             f"ratio {c['ratio']:.3f}")
                elif c:
                    L.append(f"   {label}: {c['error']}")
            mb = rp.get("multi_bag")
            if mb and "error" not in mb:
                L.append(f"   {len(mb['bags'])} bags: --jobs 1 {mb['jobs1_s']:.1f} s, --jobs 2 {mb['jobs2_s']:.1f} s "
                         f"(runs {_fl(mb.get('jobs1_runs_s'))} / {_fl(mb.get('jobs2_runs_s'))} s, CPU "
                         f"{_fl(mb.get('jobs1_cpu_s'))} / {_fl(mb.get('jobs2_cpu_s'))} s), "
                         f"speed-up {mb['speedup']:.2f}; "
                         f"per-bag results identical: {mb['identical']}")
            elif mb:
                L.append(f"   several bags: {mb['error']}")
    st = res.get("startup")
    if st:
        L += ["", "4. start-up: process start -> the node's 'estimating ...' log line (subscriptions, timers, service "
              "created), rcutils stamp; VmRSS right after"]
        for label, r in [*((f"node, warm cache, run {k + 1}", r) for k, r in enumerate(st.get("warm_runs", []))),
                         ("node, cold cache (FLEXMANIP_NUMBA_CACHE empty)", st.get("cold")),
                         ("passthrough --mocap (ptm_single), 'ready:'", st.get("ptm_single")),
                         ("passthrough --raw (ptr_single), 'ready:'", st.get("ptr_single"))]:
            if not r:
                continue
            if "error" in r:
                L.append(f"   {label:48s} {r['error']}")
            else:
                L.append(f"   {label:48s} {r['seconds']:7.2f} s  (CPU {_f(r.get('cpu_s'), '.2f')} s)   "
                         f"VmRSS {_f((r.get('rss_kib') or 0) / 1024)} MiB")
    prev = res.get("previous")
    before = headline(prev) if prev else {}
    now = headline(res)
    L += ["", "targets (issue 19), ratios to baselines of the same run; 'run before' = the same ratio in "
          + (f"{prev.get('path')} ({prev.get('started', '?')}{', --quick' if prev.get('quick') else ''})" if prev
             else "no earlier run (out/bench.json)") + ":"]
    L.append(f"   {'':4s}  {'measurement':58s} {'this run':>30s} {'target':>14s}   {'run before'}")
    for key, (label, want, ok_fn) in HEADLINE.items():
        got, text = now.get(key, (None, "-"))
        ok = None if got is None else ok_fn(got, now)
        b = before.get(key, (None, "-"))[1]
        L.append(f"   {_verdict(ok):4s}  {label:58s} {text:>30s} {want:>14s}   {b}")
    L.append(f"total {res['seconds']:.0f} s")
    return "\n".join(L)


def _pair(live: dict[str, Any], rate: float, floor: str | None = None,
          kind: str = "standard") -> tuple[dict[str, Any] | None, dict[str, Any] | None]:
    ex = live.get("node_executor") or "single"
    return _seg(live, "node", rate, kind), _seg(live, floor or f"ptm_{ex}", rate, kind)


def _cpu_per_est(sg: dict[str, Any]) -> float:
    """CPU µs per estimate (per input wrench handled) of a merged segment."""
    return _ratio(sg["node_cpu_pct"] * 1e4, sg["estimate_rate"])


def ladder_check(live: dict[str, Any]) -> dict[str, Any] | None:
    """Node p50 vs the pass-through's at every ladder rate up to T_LADDER_FRACTION x its highest loss-free rate.

    Each rate's segments merged (standard repeats, sweep retries); a rate the node was not run at (it left
    the sweep) counts as failing (value inf)."""
    ex = live.get("node_executor") or "single"
    hp = highest_no_miss(live, f"ptm_{ex}")
    if not hp or not any(s["target"] == "node" for s in live.get("segments", [])):
        return None
    limit = T_LADDER_FRACTION * hp
    rates = sorted({s["rate"] for s in live.get("segments", []) if s["target"] == f"ptm_{ex}" and not s.get("load")
                    and s["rate"] <= limit})
    rows = []
    for rate in rates:
        n, p = _pair(live, rate, kind="ladder")
        a = n["latency_us"]["p50"] if n else None
        b = p["latency_us"]["p50"] if p else None
        v = (a - T_P50_SLACK_US) / b if a is not None and b else math.inf
        rows.append({"rate": rate, "node_p50": a, "pt_p50": b, "value": v})
    return {"limit": limit, "highest_pt": hp, "rates": rows,
            "worst": max(rows, key=lambda r: r["value"]) if rows else None}


def headline(res: dict[str, Any]) -> dict[str, tuple[float | None, str]]:
    """The issue-19 figures of one bench result: key -> (value compared with its target, text)."""
    out: dict[str, tuple[float | None, str]] = {}
    vs = (res.get("core") or {}).get("vs_reference") or {}
    for key in ("bag", "rest"):
        v = vs.get(key)
        if v:
            a, b = v["current"]["total_per_wrench_us"], v["reference"]["total_per_wrench_us"]
            out[f"core_{key}"] = (v["ratio"], f"{v['ratio']:.3f} ({a:.0f} / {b:.0f} µs)")
    live = res.get("live") or {}
    if live.get("segments"):
        n1, p1 = _pair(live, 1000.0)
        r1 = _seg(live, RAW, 1000.0)
        if n1 and p1:
            # CPU per input wrench handled: the same as the process CPU ratio when neither misses any, and
            # not flattered by a saturated node (its CPU stops at a core while it drops samples)
            a, b = _cpu_per_est(n1), _cpu_per_est(p1)
            r = _ratio(a, b)
            out["cpu"] = (r, f"{r:.2f} ({a:.0f} / {b:.0f} µs)")
            if r1:
                c = _cpu_per_est(r1)
                r = _ratio(a, c)
                out["cpu_raw"] = (r, f"{r:.2f} ({a:.0f} / {c:.0f} µs)")
            # a latency ratio needs a pass-through that kept up in those windows (the rule of the "missing"
            # target): one that dropped samples was queueing, and any node would look fast beside it
            valid = p1["missing"] == 0
            why = "" if valid else f"; n/a: ptm missed {p1['missing']}"
            a, b = n1["latency_us"]["p50"], p1["latency_us"]["p50"]
            out["p50"] = ((a - T_P50_SLACK_US) / b if b and valid else None,
                          f"{_ratio(a, b):.2f} ({a:.0f} / {b:.0f} µs{why})")
            a, b = n1["latency_us"]["p99"], p1["latency_us"]["p99"]
            out["p99"] = (_ratio(a, b) if valid else None, f"{_ratio(a, b):.2f} ({a:.0f} / {b:.0f} µs{why})")
        worst = 0
        rates = []
        for rate in STANDARD:
            n, p = _pair(live, rate)
            if n and p and p["missing"] == 0:
                worst = max(worst, n["missing"])
                rates.append(f"{rate / 1000:g}")
        if rates:
            out["missing"] = (float(worst), f"{worst} (at {'/'.join(rates)} kHz)")
        elif _pair(live, 1000.0)[0]:
            out["missing"] = (None, "n/a: ptm missed samples at every standard rate")
        # beside one busy process: per repeat (the same interleaved round), node vs ptm
        ex = live.get("node_executor") or "single"
        busy = [s for s in live["segments"] if s.get("load") == "busy1"]
        if busy:
            worst, reps = 0, 0
            for rep in sorted({s["rep"] for s in busy}):
                n = next((s for s in busy if s["target"] == "node" and s["rep"] == rep), None)
                p = next((s for s in busy if s["target"] == f"ptm_{ex}" and s["rep"] == rep), None)
                if n and p and p["missing"] == 0:
                    worst, reps = max(worst, n["missing"]), reps + 1
            out["busy_missing"] = (float(worst) if reps else None,
                                   f"{worst} ({reps} of {len({s['rep'] for s in busy})} windows)" if reps
                                   else "pass-through missed samples in every window")
            nb, pb = _pair(live, 1000.0, kind="busy1")
            if nb and pb:
                a, b = nb["latency_us"]["p50"], pb["latency_us"]["p50"]
                why = "" if pb["missing"] == 0 else f"; n/a: ptm missed {pb['missing']}"
                out["busy_p50"] = (_ratio(a, b) if not why else None, f"{_ratio(a, b):.2f} ({a:.0f} / {b:.0f} µs{why})")
        lad = ladder_check(live)
        if lad and lad["worst"]:
            w = lad["worst"]
            out["ladder"] = (w["value"], f"{_f(w['value'], '.2f')} at {w['rate']:.0f} Hz (<= {lad['limit']:.0f} Hz)")
        hn, hp = highest_no_miss(live, "node"), highest_no_miss(live, f"ptm_{ex}")
        r = _ratio(hn, hp)
        out["nomiss"] = (r if math.isfinite(r) else None, f"{r:.2f} ({_f(hn)} / {_f(hp)} Hz)")
        rss = live.get("rss_kib") or {}
        if rss.get("node") and rss.get(f"ptm_{ex}"):
            out["rss_live"] = (None, f"{rss['node'] / 1024:.0f} / {rss[f'ptm_{ex}'] / 1024:.0f}"
                               + (f" / {rss[RAW] / 1024:.0f}" if rss.get(RAW) else "") + " MiB")
    rp = res.get("replay") or {}
    wc = rp.get("whole_command") or {}
    if "ratio" in wc:
        out["command"] = (wc["ratio"], f"{wc['ratio']:.3f}")
    if "ceiling_ratio" in wc:
        out["command_ceiling"] = (None, f"{wc['ceiling_ratio']:.3f} ({wc['kernel_start_s']:.2f} s to load numba and "
                                  f"the kernels, {min(wc['read_all_s']):.2f} s to read the bag)")
    dm = rp.get("demo") or {}
    if "ratio" in dm:
        out["demo"] = (dm["ratio"], f"{dm['ratio']:.3f}")
    mb = rp.get("multi_bag") or {}
    if "speedup" in mb:
        out["multi"] = (mb["speedup"] if mb.get("identical") else 0.0,
                        f"{mb['speedup']:.2f}" + ("" if mb.get("identical") else " (results differ)"))
    st = res.get("startup") or {}
    for key in ("warm", "cold"):
        r = st.get(key) or {}
        if "seconds" in r:
            helpers = f" + {r['cpu_children_s']:.1f} s in helpers" if r.get("cpu_children_s") else ""
            out[f"start_{key}"] = (r["seconds"], f"{r['seconds']:.2f} s (CPU {_f(r.get('cpu_s'), '.1f')} s{helpers})")
    if (st.get("warm") or {}).get("rss_kib"):
        pt = (st.get("ptm_single") or {}).get("rss_kib")
        out["rss"] = (None, f"{st['warm']['rss_kib'] / 1024:.0f} / " + (f"{pt / 1024:.0f}" if pt else "-") + " MiB")
    return out


def _none_ok(v: Any, _: Any) -> None:
    return None


STANDARD = (1000.0, 2000.0, 5000.0)
HEADLINE: dict[str, tuple[str, str, Any]] = {
    "core_bag": ("Estimator µs per F/T sample, new / 400a2ad, bag", f"<= {T_CORE_RATIO}",
                 lambda v, _: v <= T_CORE_RATIO),
    "core_rest": ("Estimator µs per F/T sample, new / 400a2ad, rig at rest", f"<= {T_CORE_RATIO}",
                  lambda v, _: v <= T_CORE_RATIO),
    "cpu": ("live 1 kHz: CPU per wrench node / ptm_single", f"<= {T_CPU_RATIO}", lambda v, _: v <= T_CPU_RATIO),
    "cpu_raw": ("live 1 kHz: CPU per wrench node / raw pass-through", f"<= {T_CPU_RAW_RATIO}",
                lambda v, _: v <= T_CPU_RAW_RATIO),
    "p50": ("live 1 kHz: latency p50 node / ptm_single", f"<= {T_P50_RATIO} +50 µs", lambda v, _: v <= T_P50_RATIO),
    "p99": ("live 1 kHz: latency p99 node / ptm_single", f"<= {T_P99_RATIO}", lambda v, _: v <= T_P99_RATIO),
    "missing": ("live: node missing where ptm_single misses none", "0", lambda v, _: v == 0),
    "busy_missing": ("1 busy process, 1 kHz: node missing where ptm misses none", "0", lambda v, _: v == 0),
    "busy_p50": ("1 busy process, 1 kHz: latency p50 node / ptm_single", f"<= {T_LOADED_P50_RATIO}",
                 lambda v, _: v <= T_LOADED_P50_RATIO),
    "ladder": (f"ladder <= {T_LADDER_FRACTION}x ptm's loss-free rate: worst p50 ratio", f"<= {T_P50_RATIO} +50 µs",
               lambda v, _: v <= T_P50_RATIO),
    "nomiss": ("highest loss-free rate node / ptm_single (information)", "-", _none_ok),
    "command": ("one bag, whole command / rosbags read all", f">= {T_COMMAND_RATIO}",
                lambda v, _: v >= T_COMMAND_RATIO),
    "command_ceiling": ("one bag: read all / (numba and kernels' start + read all) (information)", "-", _none_ok),
    "demo": ("make demo's replay / rosbags read all", f">= {T_DEMO_RATIO}", lambda v, _: v >= T_DEMO_RATIO),
    "multi": ("4 bags: --jobs 1 time / --jobs 2 time", f">= {T_MULTI_SPEEDUP}", lambda v, _: v >= T_MULTI_SPEEDUP),
    "start_warm": ("node start-up to ready, warm numba cache", f"<= {T_START_WARM_S:g} s",
                   lambda v, _: v <= T_START_WARM_S),
    "start_cold": ("node start-up to ready, cold numba cache", f"<= {T_START_COLD_S:g} s",
                   lambda v, _: v <= T_START_COLD_S),
    "rss": ("VmRSS after start-up, node / ptm_single (information)", "-", _none_ok),
    "rss_live": ("VmRSS after the live run, node / ptm / raw (information)", "-", _none_ok),
}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--skip", default="", help="comma-separated: core,live,replay,startup,cold")
    ap.add_argument("--nice", type=int, default=0, help="niceness of the live processes (e.g. -10 on a busy box)")
    ap.add_argument("--repeats", type=int, default=3, help="repeats of each standard-rate live segment and of the "
                    "busy-process windows, alternations of the core's current/reference runs")
    ap.add_argument("--out", default=str(common.ROOT / "out" / "bench.json"))
    args = ap.parse_args(argv)
    skip = set(filter(None, args.skip.split(",")))
    t0 = time.monotonic()
    common.ros_env()
    res: dict[str, Any] = {"machine": common.machine_info(), "ros_domain_id": os.environ["ROS_DOMAIN_ID"],
                           "params_file": str(common.PARAMS_FILE), "started": time.strftime("%Y-%m-%d %H:%M"),
                           "quick": args.quick, "skipped": sorted(skip)}
    if "core" not in skip:
        print("core ...", file=sys.stderr, flush=True)
        import bench_core

        res["core"] = bench_core.run(repeats=args.repeats, seconds=3.0 if args.quick else 8.0)
        try:
            import bench_callbacks

            res["callbacks"] = bench_callbacks.run()
        except Exception as exc:
            res["callbacks"] = {"error": repr(exc)}
    if "replay" not in skip:
        print("replay ...", file=sys.stderr, flush=True)
        import bench_replay

        res["replay"] = bench_replay.run(with_baseline=False)
    if "startup" not in skip:
        print("startup ...", file=sys.stderr, flush=True)
        import bench_startup

        res["startup"] = bench_startup.run(cold="cold" not in skip)
    if "live" not in skip:
        print("live ...", file=sys.stderr, flush=True)
        import bench_live

        res["live"] = bench_live.run(quick=args.quick, nice=args.nice, repeats=args.repeats)
    res["seconds"] = time.monotonic() - t0
    res["machine"]["loadavg_end"] = os.getloadavg()
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    if out.exists():  # the run before, for the table's last column (its own "previous" dropped)
        try:
            prev = json.loads(out.read_text())
            prev.pop("previous", None)
            prev["path"] = str(out)
            res["previous"] = prev
        except (OSError, ValueError):
            pass
    out.write_text(json.dumps(res, indent=1))
    print(table(res))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Fault injection on a bag excerpt (issue 20, item 4): the faults of real sensors, and what they do to λ.

An excerpt of a bag is read once into the converted input stream the offline replay hands to the estimator
(:class:`~flexmanip_estimator.replay.bag.BagReader` + :func:`~flexmanip_estimator.io.feed.convert_any`, then
:func:`~flexmanip_estimator.io.feed.dispatch`, in log-time order; ``Estimator.tare`` just before the first input
wrench, as :func:`~flexmanip_estimator.replay.run.run_replay` does). A seeded schedule of faults, spaced apart,
is injected into a copy of that stream by one injector per kind, and the clean and the faulted streams are fed
through the real :class:`~flexmanip_estimator.estimation.estimator.Estimator` (built from the bag's params file
as the replay builds it). Per fault: max |Δλ| (per axis and norm; Δλ = λ faulted − λ clean at the same F/T
stamp) over the window from the fault to the next one, whether an estimate was published at every faulted
F/T stamp, and the rejections in that window.

Fault kinds (``channel``: 0-5 = fx fy fz tx ty tz for the F/T; the axis 0-2 of a pose jump; the marker of a
ghost; the input role of a stamp fault; ``n``: consecutive samples; ``size``: N, N m, m or s):

* ``ft_spike``: ``size`` added to ``channel`` for ``n`` samples (n > 1: a burst);
* ``ft_zero``: all six channels read 0 (a zero packet) for ``n`` samples;
* ``ft_repeat``: the previous packet's six values again, at the sample's own stamp (a stale packet), ``n`` samples;
* ``ft_nan``: ``channel`` is NaN for ``n`` samples;
* ``ft_saturation``: ``channel`` reads its full scale ``size`` for ``n`` samples (clipped at the rail);
* ``pose_jump``: the pose's position moved ``size`` m along axis ``channel`` for ``n`` samples;
* ``quat_flip``: the pose's quaternion q -> -q (the same rotation) for ``n`` samples;
* ``marker_swap``: the tip and the mid marker swapped for ``n`` marker messages (240 at 240 Hz: a second);
* ``ghost_marker``: marker ``channel`` moved ``size`` m (along world x) for ``n`` samples;
* ``stamp_backwards``: the message of input ``channel`` re-sent right after itself with a stamp ``size`` s older;
* ``duplicate``: the message of input ``channel`` sent twice (the same stamp and values).

``python -m flexmanip_estimator.validation.faults BAG`` runs the suite (:func:`suite_faults`) and the
recording of issue 20's targets (:func:`run_scenario`: one F/T fault every 0.5 s plus the mocap faults,
scored against the bag's truth). No ROS import here.
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import sys
import time
from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from flexmanip_estimator.estimation.interface import ContactEstimator, Input, Reason, Rejection
from flexmanip_estimator.io.convert import MessageError
from flexmanip_estimator.io.feed import Converted, convert_any, dispatch
from flexmanip_estimator.replay.bag import BagReader, role_topics
from flexmanip_estimator.replay.metrics import compare
from flexmanip_estimator.replay.run import make_estimator
from flexmanip_estimator.rig import RigParams

NS = 1_000_000_000
MS = 1_000_000
ROLES = ("pose", "twist", "markers", "input_wrench")
ROLE_INPUT = {"pose": Input.POSE, "twist": Input.TWIST, "markers": Input.MARKERS, "input_wrench": Input.WRENCH}
CHANNELS = ("fx", "fy", "fz", "tx", "ty", "tz")
FT_KINDS = ("ft_spike", "ft_zero", "ft_repeat", "ft_nan", "ft_saturation")
MOCAP_KINDS = ("pose_jump", "quat_flip", "marker_swap", "ghost_marker", "stamp_backwards", "duplicate")
KINDS = FT_KINDS + MOCAP_KINDS
FORCE_SIZES = (1.0, 3.0, 10.0, 30.0, 100.0)      # N, issue 20: spikes of 1-100 N on each force channel
TORQUE_SIZES = (0.01, 0.03, 0.1, 0.3, 1.0)       # N m, and 0.01-1 N m on each torque channel
TARGET_SINGLE_N = 0.1     # N: max |Δλ| after any single-sample F/T fault (issue 20)
TARGET_BURST_N = 0.2      # N: after a burst of up to 3 ms
TARGET_MOCAP_N = 0.05     # N: what pose jumps, marker swaps and quaternion flips do today (issue 20, before)
NOISE_FAULT_SIGMAS = 5.0  # a spike below 5σ of the measured noise is noise, used as a normal sample


# ------------------------------------------------------------------------------------------------ the stream
@dataclass
class Msg:
    """One input message as the replay hands it over: its role, log time and converted tuple.

    ``c`` is None for a message the converters could not read (it reaches no estimator, as in the replay).
    ``fault``: the index of the fault that changed or added it in a faulted stream, else -1; ``orig``: the
    clean message it replaced (None for one the fault added).
    """

    role: str
    log_ns: int
    c: Converted | None
    fault: int = -1
    orig: Msg | None = None

    @property
    def stamp_ns(self) -> int:
        """The header stamp (the log time for an unreadable message)."""
        return int(self.c[0]) if self.c is not None else self.log_ns


@dataclass
class Excerpt:
    """An excerpt of a bag: the input messages in log-time order, the contact references, the params."""

    bag: Path
    params: dict[str, Any]
    params_path: str
    start_ns: int                   # the bag's first log time
    stop_ns: int
    msgs: list[Msg]
    truth: tuple[np.ndarray, np.ndarray] | None = None      # (stamps (n,), λ (n, 3)) of the truth topic
    measured: tuple[np.ndarray, np.ndarray] | None = None   # of the measured contact wrench
    tare_window_s: float = 0.5
    end_ns: int = 0                 # the bag's last log time (whatever the excerpt's length)

    @property
    def first_wrench_ns(self) -> int | None:
        """Stamp of the first input wrench."""
        return next((m.stamp_ns for m in self.msgs if m.role == "input_wrench"), None)

    @property
    def wrench_count(self) -> int:
        """Input wrench messages of the (clean) excerpt."""
        return sum(m.role == "input_wrench" for m in self.msgs)

    def wrench_array(self) -> tuple[np.ndarray, np.ndarray]:
        """(stamps (n,), raw sensor F/T (n, 6)) of the readable input wrenches."""
        ws = [m for m in self.msgs if m.role == "input_wrench" and m.c is not None]
        st = np.array([m.stamp_ns for m in ws], dtype=np.int64)
        v = np.array([_ft_values(m.c) for m in ws if m.c is not None], dtype=float).reshape(-1, 6)
        return st, v


def read_excerpt(bag: str | Path, params_path: str | Path | None = None, *, seconds: float | None = None,
                 tare_window_s: float = 0.5, measured_topic: str | None = None,
                 truth_topic: str | None = None) -> Excerpt:
    """The first ``seconds`` s of log time of ``bag`` (all of it: None) as the replay's converted stream.

    ``params_path``: the estimator's params file (default ``<bag>.params.yaml`` next to the bag folder).
    """
    from flexmanip_estimator.params import load_params_file

    bag = Path(bag)
    if params_path is None:
        params_path = bag.parent / f"{bag.name}.params.yaml"
    params = load_params_file(params_path)
    topics = role_topics(params, measured_topic, truth_topic)
    msgs: list[Msg] = []
    refs: dict[str, tuple[list[int], list[np.ndarray]]] = {"measured": ([], []), "truth": ([], [])}
    with BagReader(bag, topics) as reader:
        info = reader.info()
        stop_ns = info.end_ns + 1 if seconds is None else info.start_ns + round(seconds * NS)
        roles = tuple(r for r in (*ROLES, "measured", "truth") if r in info.topics)

        def fallback(inp: Input, data: bytes) -> Any:
            return reader.deserialize(data, "input_wrench" if inp is Input.WRENCH else inp.value)

        for role, log_ns, data in reader.raw_messages(roles, stop_ns=stop_ns):
            inp = ROLE_INPUT.get(role, Input.WRENCH)
            try:
                c = convert_any(inp, data, fallback)
            except MessageError:
                if role in ROLE_INPUT:
                    msgs.append(Msg(role, log_ns, None))
                continue
            if role in ROLE_INPUT:
                msgs.append(Msg(role, log_ns, c))
            else:
                refs[role][0].append(int(c[0]))
                refs[role][1].append(np.asarray(c[2], dtype=float))
    ref = {k: (np.asarray(s, dtype=np.int64), np.asarray(v, dtype=float).reshape(-1, 3)) if s else None
           for k, (s, v) in refs.items()}
    return Excerpt(bag, dict(params), str(params_path), info.start_ns, stop_ns, msgs, ref["truth"],
                   ref["measured"], tare_window_s, end_ns=info.end_ns)


def measured_noise(ex: Excerpt, *, from_s: float = 0.0) -> np.ndarray:
    """σ (6,) of the input F/T's white noise per channel, from third differences of the raw samples.

    (A smooth signal's third differences are ~0; white noise's have variance 20 σ². Robust: from the median
    absolute deviation.) ``from_s``: only samples stamped that long after the first wrench.
    """
    st, v = ex.wrench_array()
    if st.size and from_s > 0:
        v = v[st >= st[0] + round(from_s * NS)]
    d3 = np.diff(v, n=3, axis=0)
    mad = np.median(np.abs(d3 - np.median(d3, axis=0)), axis=0)
    return 1.4826 * mad / math.sqrt(20.0)


# ------------------------------------------------------------------------------------------------ faults
@dataclass
class Fault:
    """One fault: ``kind`` (:data:`KINDS`) from stamp ``t_ns`` on, ``channel``, ``size``, ``n`` samples."""

    kind: str
    t_ns: int
    channel: int | str = 0
    size: float = 0.0
    n: int = 1
    label: str = ""

    @property
    def role(self) -> str:
        """The input role the fault is injected into."""
        if self.kind.startswith("ft_"):
            return "input_wrench"
        if self.kind in ("pose_jump", "quat_flip"):
            return "pose"
        if self.kind in ("marker_swap", "ghost_marker"):
            return "markers"
        return str(self.channel)

    @property
    def is_ft(self) -> bool:
        """An F/T fault (of the input wrench's values)."""
        return self.kind in FT_KINDS

    def describe(self) -> str:
        """A short name: kind, channel, size, samples."""
        if self.label:
            return self.label
        ch = self.channel
        if self.kind in ("ft_spike", "ft_nan", "ft_saturation"):
            ch = CHANNELS[int(ch)]
        elif self.kind == "pose_jump":
            ch = "xyz"[int(ch)]
        elif self.kind == "ghost_marker":
            ch = f"marker {ch}"
        elif self.kind in ("ft_zero", "ft_repeat", "quat_flip", "marker_swap"):
            ch = ""
        parts = [self.kind, str(ch)] if ch != "" else [self.kind]
        return " ".join(parts) + (f" x{self.n}" if self.n > 1 else "")


def _ft_values(c: Converted) -> np.ndarray:
    return np.concatenate((np.asarray(c[2], dtype=float), np.asarray(c[3], dtype=float)))


def _with_ft(c: Converted, v: np.ndarray) -> Converted:
    return c[0], c[1], np.array(v[:3], dtype=float), np.array(v[3:], dtype=float)


def _ft_inject(f: Fault, c: Converted, prev: Converted | None) -> Converted:
    v = _ft_values(c)
    ch = int(f.channel) if f.kind in ("ft_spike", "ft_nan", "ft_saturation") else 0
    if f.kind == "ft_spike":
        v[ch] += f.size
    elif f.kind == "ft_zero":
        v[:] = 0.0
    elif f.kind == "ft_repeat":
        v = _ft_values(prev) if prev is not None else v
    elif f.kind == "ft_nan":
        v[ch] = math.nan
    elif f.kind == "ft_saturation":
        v[ch] = f.size
    return _with_ft(c, v)


def _mocap_inject(f: Fault, c: Converted) -> Converted:
    if f.kind == "pose_jump":
        p = np.array(c[2], dtype=float)
        p[int(f.channel)] += f.size
        return c[0], c[1], p, c[3]
    if f.kind == "quat_flip":
        return c[0], c[1], c[2], -np.asarray(c[3], dtype=float)
    pts = np.array(c[2], dtype=float)
    if f.kind == "marker_swap":
        pts[[0, 1]] = pts[[1, 0]]
    else:  # ghost_marker
        pts[int(f.channel), 0] += f.size
    return c[0], c[1], pts


def _restamp(c: Converted, stamp_ns: int) -> Converted:
    return (stamp_ns, *c[1:])


def inject(msgs: Sequence[Msg], faults: Sequence[Fault]) -> list[Msg]:
    """A copy of ``msgs`` with every fault injected (``Msg.fault`` = the fault's index in ``faults``).

    A fault acts on the first ``n`` readable messages of its role stamped at or after ``t_ns``; a stamp
    fault (``stamp_backwards``, ``duplicate``) adds one message right after the first of them.
    """
    out = list(msgs)
    by_role: dict[str, list[int]] = {r: [] for r in ROLES}
    for i, m in enumerate(out):
        if m.c is not None:
            by_role[m.role].append(i)
    stamps = {r: np.array([out[i].stamp_ns for i in idx], dtype=np.int64) for r, idx in by_role.items()}
    extra: list[tuple[int, Msg]] = []  # (insert after index, message)
    for k, f in enumerate(faults):
        role = f.role
        idx = by_role[role]
        j0 = int(np.searchsorted(stamps[role], f.t_ns))
        if j0 >= len(idx):
            raise ValueError(f"fault {f.describe()} at {f.t_ns} ns: no {role} message at or after it")
        if f.kind in ("stamp_backwards", "duplicate"):
            m = out[idx[j0]]
            assert m.c is not None
            c = m.c if f.kind == "duplicate" else _restamp(m.c, m.stamp_ns - round(f.size * NS))
            extra.append((idx[j0], Msg(role, m.log_ns, c, k, None)))
            continue
        for j in range(j0, min(j0 + max(1, f.n), len(idx))):
            m = out[idx[j]]
            assert m.c is not None
            if f.is_ft:
                prev = out[idx[j - 1]].c if j > 0 else None
                c = _ft_inject(f, m.c, prev)
            else:
                c = _mocap_inject(f, m.c)
            out[idx[j]] = Msg(m.role, m.log_ns, c, k, m)
    for after, m in sorted(extra, key=lambda e: e[0], reverse=True):
        out.insert(after + 1, m)
    return out


def faulted_stamps(msgs: Sequence[Msg], k: int) -> list[int]:
    """The stamps of the input wrenches fault ``k`` changed (the original stamps, not an added copy's)."""
    return [m.stamp_ns for m in msgs if m.fault == k and m.orig is not None and m.role == "input_wrench"]


# ------------------------------------------------------------------------------------------------ schedules
def suite_faults(*, force_sizes: Iterable[float] = FORCE_SIZES, torque_sizes: Iterable[float] = TORQUE_SIZES,
                 burst: int = 3, noise_sigma: Sequence[float] | np.ndarray | None = None, long_swap: int = 240,
                 mocap: bool = True, ft: bool = True, markers: bool = True) -> list[Fault]:
    """Issue 20's family, unscheduled (``t_ns`` 0): every fault kind on every channel at its sizes.

    F/T: a single-sample spike of each size on each channel; a ``burst``-sample spike (10 N, 0.1 N m) on each
    channel; zero, repeated packets (single and burst); a NaN in each channel; saturation of fz and tx for a
    burst; with ``noise_sigma`` (σ per channel) a 3σ spike on fx and tx (noise, not a fault). Mocap: pose jumps
    of 1, 2, 3, 5 cm (x, y, z, x), quaternion flips, single marker swaps, a ``long_swap``-sample swap, a 3 cm
    ghost of each marker, a stamp going back 20 ms and a duplicate of each input.
    """
    out: list[Fault] = []
    if ft:
        fs, ts = tuple(force_sizes), tuple(torque_sizes)
        for ch in range(6):
            for s in (fs if ch < 3 else ts):
                out.append(Fault("ft_spike", 0, ch, float(s)))
        for ch in range(6):
            out.append(Fault("ft_spike", 0, ch, 10.0 if ch < 3 else 0.1, burst))
        out += [Fault("ft_zero", 0), Fault("ft_zero", 0, n=burst), Fault("ft_repeat", 0),
                Fault("ft_repeat", 0, n=burst)]
        out += [Fault("ft_nan", 0, ch) for ch in range(6)]
        out += [Fault("ft_saturation", 0, 2, 40.0, burst), Fault("ft_saturation", 0, 3, 2.0, burst)]
        if noise_sigma is not None:
            for ch in (0, 3):
                s = 3.0 * float(noise_sigma[ch])
                out.append(Fault("ft_spike", 0, ch, s, label=f"ft_spike {CHANNELS[ch]} 3σ (noise)"))
    if mocap:
        out += [Fault("pose_jump", 0, ax, d) for ax, d in ((0, 0.01), (1, 0.02), (2, 0.03), (0, 0.05))]
        out += [Fault("quat_flip", 0) for _ in range(3)]
        if markers:
            out += [Fault("marker_swap", 0) for _ in range(3)]
            out += [Fault("marker_swap", 0, n=long_swap)]
            out += [Fault("ghost_marker", 0, mk, 0.03) for mk in (0, 1)]
        roles = ROLES if markers else tuple(r for r in ROLES if r != "markers")
        out += [Fault("stamp_backwards", 0, r, 0.02) for r in roles]
        out += [Fault("duplicate", 0, r) for r in roles]
    return out


def suite_shape(ex: Excerpt) -> dict[str, Any]:
    """``suite_faults`` arguments for a recording.

    A burst of 3 ms of its F/T samples (3 at 1 kHz, 1 at 500 Hz), a 1 s marker swap at its mocap rate, no
    marker faults without markers.
    """

    def rate(role: str) -> float:
        st = np.array([m.stamp_ns for m in ex.msgs if m.role == role], dtype=np.int64)
        return float(NS / np.median(np.diff(st))) if st.size > 2 else 0.0

    ft, mk = rate("input_wrench"), rate("markers")
    return {"burst": max(1, math.floor(3e-3 * ft + 1e-6)), "long_swap": max(1, round(mk)) if mk else 0,
            "markers": mk > 0}


def _duration_ns(f: Fault) -> int:
    rate = 1000.0 if f.is_ft else 240.0
    return round(max(0, f.n - 1) * NS / rate)


def schedule(faults: Sequence[Fault], t0_ns: int, *, spacing_s: float = 0.15, seed: int = 0,
             shuffle: bool = True, jitter_s: float = 0.01) -> list[Fault]:
    """``faults`` placed from ``t0_ns`` on, ``spacing_s`` apart (after a multi-sample fault's end), seeded order.

    Each start is jittered by up to ``jitter_s`` (so the faults do not all fall on one phase of the mocap).
    """
    rng = np.random.default_rng(seed)
    order = rng.permutation(len(faults)) if shuffle else np.arange(len(faults))
    t = t0_ns
    out: list[Fault] = []
    for i in order:
        f = faults[int(i)]
        start = t + round(float(rng.uniform(0.0, jitter_s)) * NS)
        out.append(Fault(f.kind, start, f.channel, f.size, f.n, f.label))
        t = start + _duration_ns(f) + round(spacing_s * NS)
    return out


def scenario_faults(t0_ns: int, t1_ns: int, *, period_s: float = 0.5, seed: int = 0,
                    mocap: bool = True, burst: int = 3, markers: bool = True, long_swap: int = 240) -> list[Fault]:
    """Issue 20's recording: one F/T fault every ``period_s`` on a random channel, plus the mocap faults.

    F/T: kind drawn from single spike (50 %), 2-``burst`` sample burst (20 %; at most 3 ms of the recording's
    samples, a single spike where that is one sample), zero, repeated, NaN packet (10 % each);
    spike sizes log-uniform in 1-100 N (force channels) or 0.01-1 N m (torque channels). Mocap: half-way
    between two F/T faults, in turn a pose jump (1-5 cm), a quaternion flip, a marker swap, a ghost marker,
    a backwards stamp, a duplicated message; once, a marker swap of a second.
    """
    rng = np.random.default_rng(seed)
    period = round(period_s * NS)
    out: list[Fault] = []
    t = t0_ns
    k = 0
    long_swap_done = False
    while t < t1_ns:
        ch = int(rng.integers(0, 6))
        u = float(rng.random())
        lo, hi = (1.0, 100.0) if ch < 3 else (0.01, 1.0)
        size = float(math.exp(rng.uniform(math.log(lo), math.log(hi)))) * float(rng.choice([-1.0, 1.0]))
        if u < 0.5:
            out.append(Fault("ft_spike", t, ch, size))
        elif u < 0.7:
            n = int(rng.integers(2, 4))  # drawn whatever the rate, so that the schedule's draws stay the same
            out.append(Fault("ft_spike", t, ch, size, max(1, min(n, burst))))
        elif u < 0.8:
            out.append(Fault("ft_zero", t))
        elif u < 0.9:
            out.append(Fault("ft_repeat", t))
        else:
            out.append(Fault("ft_nan", t, ch))
        tm = t + period // 2
        if mocap and tm < t1_ns:
            which = k % 6
            if which == 0:
                out.append(Fault("pose_jump", tm, int(rng.integers(0, 3)), float(rng.uniform(0.01, 0.05))))
            elif which == 1:
                out.append(Fault("quat_flip", tm))
            elif which == 2:
                if not long_swap_done and tm + NS + period < t1_ns:
                    out.append(Fault("marker_swap", tm, n=long_swap))
                    long_swap_done = True
                else:
                    out.append(Fault("marker_swap", tm))
            elif which == 3:
                out.append(Fault("ghost_marker", tm, int(rng.integers(0, 2)), float(rng.uniform(0.01, 0.05))))
            elif which == 4:
                out.append(Fault("stamp_backwards", tm, str(rng.choice(ROLES)), float(rng.uniform(0.005, 0.05))))
            else:
                out.append(Fault("duplicate", tm, str(rng.choice(ROLES))))
        t += period
        k += 1
    if not markers:  # a recording without markers: its marker faults left out (the draws above unchanged)
        out = [f for f in out if f.kind not in ("marker_swap", "ghost_marker") and f.channel != "markers"]
    return out


# ------------------------------------------------------------------------------------------------ running
@dataclass
class Run:
    """What one stream did to an estimator: every estimate (stamp, λ, index of its message), every rejection."""

    stamps: np.ndarray
    lam: np.ndarray
    msg_index: np.ndarray
    rejections: list[tuple[int, str, str]]  # (message index, input, reason)
    counters: dict[str, int]
    wall_s: float = 0.0

    def lam_at(self) -> dict[int, np.ndarray]:
        """Stamp -> λ (the last estimate of that stamp)."""
        return {int(s): v for s, v in zip(self.stamps, self.lam, strict=True)}


def build_estimator(ex: Excerpt, overrides: Mapping[str, Any] | None = None) -> ContactEstimator:
    """The replay's Estimator for the excerpt's params (plus ``overrides``, dotted names)."""
    params = {**ex.params, **dict(overrides or {})}
    return make_estimator(RigParams.from_params(params), params)


def feed(est: ContactEstimator, msgs: Sequence[Msg], *, tare_window_s: float = 0.5, tare: bool = True,
         index0: int = 0) -> Run:
    """Feed ``msgs`` through ``est`` as the replay does (tare just before the first input wrench).

    ``tare``: whether to tare at this stream's first wrench (False when continuing a stream already fed);
    ``index0``: the index of ``msgs[0]`` in the whole stream (for ``Run.msg_index``).
    """
    t_wall = time.monotonic()
    stamps: list[int] = []
    lam: list[np.ndarray] = []
    where: list[int] = []
    rej: list[tuple[int, str, str]] = []
    tared = not tare
    for i, m in enumerate(msgs, start=index0):
        inp = ROLE_INPUT[m.role]
        if m.c is None:  # reaches no estimator (as in the node and the replay)
            rej.append((i, inp.value, Reason.BAD_MESSAGE.value))
            continue
        if inp is Input.WRENCH and not tared:
            tared = True
            if tare_window_s > 0:
                est.tare(tare_window_s)
        res = dispatch(est, inp, m.c)
        if res is None:
            continue
        if isinstance(res, Rejection):
            rej.append((i, res.input.value, res.reason.value))
            continue
        stamps.append(int(res.stamp_ns))
        lam.append(np.asarray(res.lam, dtype=float))
        where.append(i)
    return Run(np.asarray(stamps, dtype=np.int64), np.asarray(lam, dtype=float).reshape(-1, 3),
               np.asarray(where, dtype=np.int64), rej, {str(k): int(v) for k, v in est.counters.items()},
               time.monotonic() - t_wall)


def run_stream(ex: Excerpt, msgs: Sequence[Msg], overrides: Mapping[str, Any] | None = None) -> Run:
    """A fresh Estimator for the excerpt, fed ``msgs``."""
    return feed(build_estimator(ex, overrides), msgs, tare_window_s=ex.tare_window_s)


@dataclass
class FaultResult:
    """What one fault did over its window (from it to the next fault).

    ``max_dlam*``: max |Δλ| with Δλ = λ faulted − λ of the reference at the same F/T stamp; the reference is
    the same estimator, copied just before the fault and fed the window without it (the fault's own effect,
    whatever the faults before it left), and for ``*_clean`` the clean run (all the faults so far).
    """

    index: int
    kind: str
    channel: int | str
    size: float
    n: int
    name: str
    t_s: float                      # the fault's stamp, s after the excerpt's first wrench
    window_s: float                 # until the next fault
    max_dlam: list[float]           # per axis x y z, N, vs the copy without this fault
    max_dlam_norm: float            # N
    end_dlam_norm: float            # N, over the window's last 20 ms (a tail that outlasts the window)
    faulted_stamps: int             # input wrenches the fault changed
    published: bool                 # an estimate at every faulted wrench stamp (mocap faults: at every wrench
    #                                 stamp of the window the reference published)
    missing: int                    # wrench stamps of the window the reference published and the faulted run not
    extra: int                      # estimates whose stamp the reference has not
    rejections: dict[str, int] = field(default_factory=dict)  # "<input>:<reason>" in the window, faulted run
    max_dlam_clean: list[float] | None = None   # per axis, vs the clean run
    max_dlam_clean_norm: float | None = None

    @property
    def single(self) -> bool:
        """A single-sample F/T fault."""
        return self.kind in FT_KINDS and self.n == 1


def fork(est: ContactEstimator) -> ContactEstimator:
    """A deep copy of an estimator that behaves exactly as the original from here on.

    ``copy.deepcopy`` alone does not: the kernel's state arrays are views into one packed buffer per dtype
    (``kernel/api.py``), and numpy deep-copies each view on its own, so the compiled kernels (handed the
    buffers) and the Python side (reading the views) no longer share memory. Here a view is copied as a view
    into the copy of its root array, at the same offset and strides.
    """
    dispatch_table: dict[type, Any] = copy._deepcopy_dispatch  # type: ignore[attr-defined]
    old = dispatch_table.get(np.ndarray)

    def copy_array(x: np.ndarray, memo: dict[int, Any]) -> np.ndarray:
        root = x
        while isinstance(root.base, np.ndarray):
            root = root.base
        if root is x or not root.flags.c_contiguous:
            return x.copy()
        rc = memo.get(id(root))
        if rc is None:
            rc = root.copy()
            memo[id(root)] = rc
            memo.setdefault(id(memo), []).append(root)  # keep it alive, as deepcopy does
        off = x.__array_interface__["data"][0] - root.__array_interface__["data"][0]
        return np.ndarray(x.shape, x.dtype, buffer=rc, offset=off, strides=x.strides)

    dispatch_table[np.ndarray] = copy_array
    try:
        return copy.deepcopy(est)
    finally:
        if old is None:
            del dispatch_table[np.ndarray]
        else:
            dispatch_table[np.ndarray] = old


def _concat(runs: Sequence[Run]) -> Run:
    if not runs:
        return Run(np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros(0, np.int64), [], {})
    return Run(np.concatenate([r.stamps for r in runs]), np.concatenate([r.lam for r in runs]),
               np.concatenate([r.msg_index for r in runs]), [x for r in runs for x in r.rejections],
               runs[-1].counters, sum(r.wall_s for r in runs))


def _windows(msgs: Sequence[Msg], n_faults: int) -> list[tuple[int, int, int]]:
    """(fault, first message, end) per fault in stream order: from its first message to the next fault's."""
    first = [len(msgs)] * n_faults
    for i, m in enumerate(msgs):
        if m.fault >= 0 and i < first[m.fault]:
            first[m.fault] = i
    order = sorted(range(n_faults), key=lambda k: first[k])
    return [(k, first[k], first[order[j + 1]] if j + 1 < len(order) else len(msgs)) for j, k in enumerate(order)]


def _clean_window(msgs: Sequence[Msg], k: int) -> list[Msg]:
    """``msgs`` without fault ``k``: its changed messages back to the originals, its added ones dropped."""
    return [m.orig if (m.fault == k and m.orig is not None) else m for m in msgs
            if not (m.fault == k and m.orig is None)]


def _max_dev(run: Run, ref: dict[int, np.ndarray], *, tail_from_ns: int | None = None) -> tuple[np.ndarray, int,
                                                                                                  float]:
    """|λ − ref| (m, 3) at the run's stamps the reference has, the count of those it has not, the tail's max."""
    have = np.array([int(s) in ref for s in run.stamps], dtype=bool)
    d = np.zeros((0, 3))
    if have.any():
        d = np.abs(run.lam[have] - np.array([ref[int(s)] for s in run.stamps[have]]))
    tail = 0.0
    if tail_from_ns is not None and d.size:
        t = run.stamps[have] >= tail_from_ns
        if t.any():
            tail = float(np.linalg.norm(d[t], axis=1).max())
    return d, int((~have).sum()), tail


def run_faulted(ex: Excerpt, msgs: Sequence[Msg], faults: Sequence[Fault], *,
                clean: Run | None = None) -> tuple[list[FaultResult], Run]:
    """Feed the faulted stream; at each fault, a :func:`fork` of the estimator gets the window without it.

    Returns the per-fault results (in the order of ``faults``) and the faulted run. With ``clean`` (the clean
    stream's run) each result also has its max |Δλ| against the clean run.
    """
    t_ref = ex.first_wrench_ns or ex.start_ns
    wins = _windows(msgs, len(faults))
    est = build_estimator(ex)
    a0 = wins[0][1] if wins else len(msgs)
    runs = [feed(est, msgs[:a0], tare_window_s=ex.tare_window_s)]
    clean_at = clean.lam_at() if clean is not None else None
    out: dict[int, FaultResult] = {}
    for k, a, b in wins:
        f = faults[k]
        window = msgs[a:b]
        twin = fork(est)
        fr = feed(est, window, tare=False, index0=a)
        rr = feed(twin, _clean_window(window, k), tare=False, index0=a)
        runs.append(fr)
        ref = rr.lam_at()
        t_b = max((m.stamp_ns for m in window), default=f.t_ns)
        d, extra, tail = _max_dev(fr, ref, tail_from_ns=t_b - 20 * MS)
        pub = set(int(s) for s in fr.stamps)
        wr = [m.stamp_ns for m in window if m.role == "input_wrench" and not (m.fault == k and m.orig is None)]
        # the stamps that must carry an estimate: those the reference (the same run without this fault) published;
        # a recording's own gaps (a tracking loss: stale_pose in both) are not the fault's
        need = [s for s in faulted_stamps(window, k) if s in ref] if f.is_ft else [s for s in wr if s in ref]
        missing = sum(s in ref and s not in pub for s in wr)
        res = FaultResult(
            k, f.kind, f.channel, f.size, f.n, f.describe(), (f.t_ns - t_ref) / NS, (t_b - f.t_ns) / NS,
            [float(x) for x in (d.max(axis=0) if d.size else np.zeros(3))],
            float(np.linalg.norm(d, axis=1).max()) if d.size else 0.0, tail, len(faulted_stamps(window, k)),
            all(s in pub for s in need), int(missing), extra,
            dict(sorted(Counter(f"{inp}:{why}" for _, inp, why in fr.rejections).items())))
        if clean_at is not None:
            dc, _, _ = _max_dev(fr, clean_at)
            res.max_dlam_clean = [float(x) for x in (dc.max(axis=0) if dc.size else np.zeros(3))]
            res.max_dlam_clean_norm = float(np.linalg.norm(dc, axis=1).max()) if dc.size else 0.0
        out[k] = res
    return [out[k] for k in range(len(faults))], _concat(runs)


@dataclass
class SuiteResult:
    """The suite on one excerpt: per fault, and the runs."""

    bag: str
    seconds: float
    seed: int
    spacing_s: float
    sigma: list[float]
    results: list[FaultResult]
    faulted: Run
    msgs: list[Msg]
    faults: list[Fault]
    clean: Run | None = None

    def by_name(self) -> dict[str, list[FaultResult]]:
        """Results grouped by :meth:`Fault.describe` (several faults share a name)."""
        out: dict[str, list[FaultResult]] = {}
        for r in self.results:
            out.setdefault(r.name, []).append(r)
        return out


def suite_start_ns(ex: Excerpt, warmup_s: float = 1.5) -> int:
    """Where the suite's first fault goes: ``warmup_s`` after the first wrench (tare done, smoother settled)."""
    fw = ex.first_wrench_ns
    assert fw is not None, "the excerpt has no input wrench"
    return fw + round(warmup_s * NS)


def suite_seconds(faults: Sequence[Fault], *, spacing_s: float = 0.15, warmup_s: float = 1.5,
                  jitter_s: float = 0.01) -> float:
    """The excerpt length (s of log time) that holds the scheduled ``faults`` (plus a window after the last)."""
    total = sum(_duration_ns(f) / NS + spacing_s + jitter_s for f in faults)
    return warmup_s + total + 0.1


def run_suite(ex: Excerpt, faults: Sequence[Fault] | None = None, *, spacing_s: float = 0.15, seed: int = 0,
              warmup_s: float = 1.5, clean: Run | bool = True) -> SuiteResult:
    """Schedule ``faults`` (default :func:`suite_faults` with the excerpt's noise), inject, run, compare.

    ``clean``: also run the clean stream and compare with it (True), a clean run already made, or not (False).
    """
    sigma = measured_noise(ex, from_s=ex.tare_window_s)
    if faults is None:
        faults = suite_faults(noise_sigma=sigma)
    sched = schedule(faults, suite_start_ns(ex, warmup_s), spacing_s=spacing_s, seed=seed)
    last = max(f.t_ns + _duration_ns(f) for f in sched) if sched else 0
    wr = [m.stamp_ns for m in ex.msgs if m.role == "input_wrench"]
    if sched and (not wr or wr[-1] < last + round(0.05 * NS)):
        raise ValueError(f"the excerpt is too short for {len(sched)} faults {spacing_s} s apart: "
                         f"{suite_seconds(faults, spacing_s=spacing_s, warmup_s=warmup_s):.1f} s needed")
    msgs = inject(ex.msgs, sched)
    clean_run = run_stream(ex, ex.msgs) if clean is True else (clean or None)
    res, faulted = run_faulted(ex, msgs, sched, clean=clean_run)
    return SuiteResult(str(ex.bag), (ex.stop_ns - ex.start_ns) / NS, seed, spacing_s, [float(s) for s in sigma],
                       res, faulted, msgs, list(sched), clean_run)


# ------------------------------------------------------------------------------------------------ scenario
def scenario_score(ex: Excerpt, run: Run, *, from_ns: int) -> dict[str, Any]:
    """RMSE and max |e| (norm) of a run's λ against the truth (else the measured contact force)."""
    ref = ex.truth if ex.truth is not None else ex.measured
    if ref is None:
        raise ValueError(f"{ex.bag}: no truth or measured contact wrench to score against")
    c = compare(run.stamps, run.lam, ref[0], ref[1], from_ns=from_ns)
    st = set(int(s) for s in run.stamps)
    wr = [m.stamp_ns for m in ex.msgs if m.role == "input_wrench" and m.stamp_ns >= from_ns]
    covered = sum(s in st for s in wr)
    return {"rmse": c["error"]["norm"]["rmse"], "max_abs": c["error"]["norm"]["max_abs"],
            "rmse_xyz": [c["error"][a]["rmse"] for a in "xyz"], "matched": c["matched"],
            "estimates_over_inputs": covered / len(wr) if wr else math.nan,
            "reference": "truth" if ex.truth is not None else "measured"}


def run_scenario(ex: Excerpt, *, period_s: float = 0.5, seed: int = 0, warmup_s: float = 1.5,
                 clean: Run | None = None, mocap: bool = True,
                 shape: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Issue 20's recording: one F/T fault every ``period_s`` plus the mocap faults, against the clean run.

    Scored from the first fault on (the tare and the smoother's settling before it are common to both runs);
    ``estimates_over_inputs``: the fraction of the excerpt's input wrenches (one per real sample, added copies
    not counted) with an estimate at their stamp.
    """
    t0 = suite_start_ns(ex, warmup_s)
    wr = [m.stamp_ns for m in ex.msgs if m.role == "input_wrench"]
    faults = scenario_faults(t0, wr[-1] - round(0.05 * NS), period_s=period_s, seed=seed, mocap=mocap,
                             **dict(shape or {}))
    msgs = inject(ex.msgs, faults)
    if clean is None:
        clean = run_stream(ex, ex.msgs)
    faulted = run_stream(ex, msgs)
    sc, sf = scenario_score(ex, clean, from_ns=t0), scenario_score(ex, faulted, from_ns=t0)
    ratio = sf["rmse"] / sc["rmse"] if sc["rmse"] > 0 else math.nan
    dc, _, _ = _max_dev(faulted, clean.lam_at())
    return {
        "faults": len(faults), "ft_faults": sum(f.is_ft for f in faults), "period_s": period_s, "seed": seed,
        "scored_from_s": (t0 - (ex.first_wrench_ns or ex.start_ns)) / NS, "clean": sc, "faulted": sf,
        "rmse_ratio": ratio, "max_dlam": float(np.linalg.norm(dc, axis=1).max()) if dc.size else 0.0,
        "targets": {"rmse_ratio": 1.1, "max_abs": 0.5, "estimates_over_inputs": 0.99},
        "meets": {"rmse_ratio": bool(ratio <= 1.1), "max_abs": bool(sf["max_abs"] <= 0.5),
                  # 0.99, or the clean recording's own coverage if its tracking losses leave less
                  "estimates_over_inputs": bool(sf["estimates_over_inputs"]
                                                >= min(0.99, sc["estimates_over_inputs"]) - 1e-12)},
    }


# ------------------------------------------------------------------------------------------------ a true step
@dataclass
class StepResult:
    """A change of the input wrench (a persisting step, or ``samples`` samples): λ of three copies of one estimator.

    From the change on: ``lam`` the estimator's, ``lam_ref`` the reference's (the same input, the reference's
    settings), ``lam_clean`` without the change; NaN where one published no estimate.
    """

    t_ns: np.ndarray          # (n,) stamps from the step on
    lam: np.ndarray           # (n, 3)
    lam_ref: np.ndarray       # (n, 3)
    lam_clean: np.ndarray     # (n, 3)
    step_ns: int
    reference_rebuilt: bool = False  # the reference settings needed a new estimator (fed the whole stream)

    def after(self, delay_s: float) -> np.ndarray:
        """Mask of the stamps at least ``delay_s`` after the step."""
        return self.t_ns >= self.step_ns + round(delay_s * NS)


def _lam_on(stamps: np.ndarray, run: Run) -> np.ndarray:
    at = run.lam_at()
    nan = np.full(3, math.nan)
    return np.array([at.get(int(s), nan) for s in stamps], dtype=float).reshape(-1, 3)


def run_step(ex: Excerpt, t_ns: int, channel: int, size: float, *, hold_s: float = 0.1, samples: int | None = None,
             reference: Mapping[str, Any] | None = None) -> StepResult:
    """A step of ``size`` on ``channel`` from stamp ``t_ns`` on, fed for ``hold_s`` (``samples``: only that many).

    The estimator is fed the clean stream up to the step once, then copied: one copy gets the clean rest, one
    the stepped rest, and a third (the reference) the stepped rest with ``reference`` applied to its settings
    (``Estimator.reconfigure``; if that refuses them, a fresh estimator with them fed the whole stream).
    """
    stop = t_ns + round(hold_s * NS)
    msgs = [m for m in ex.msgs if m.stamp_ns < stop or m.role != "input_wrench"]
    msgs = [m for m in msgs if m.stamp_ns < stop + 50 * MS]
    cut = next(i for i, m in enumerate(msgs) if m.role == "input_wrench" and m.stamp_ns >= t_ns)
    stepped = list(msgs)
    left = math.inf if samples is None else samples
    for i in range(cut, len(msgs)):
        m = msgs[i]
        if m.role == "input_wrench" and m.c is not None and m.stamp_ns >= t_ns and left > 0:
            left -= 1
            v = _ft_values(m.c)
            v[channel] += size
            stepped[i] = Msg(m.role, m.log_ns, _with_ft(m.c, v), 0, m)
    est = build_estimator(ex)
    feed(est, msgs[:cut], tare_window_s=ex.tare_window_s)
    fork_ref = fork(est)
    fork_clean = fork(est)
    step_run = feed(est, stepped[cut:], tare=False, index0=cut)
    clean_run = feed(fork_clean, msgs[cut:], tare=False, index0=cut)
    rebuilt = bool(reference) and not fork_ref.reconfigure({**ex.params, **dict(reference or {})})  # type: ignore[attr-defined]
    if rebuilt:
        fresh = build_estimator(ex, reference)
        ref_run = feed(fresh, stepped, tare_window_s=ex.tare_window_s)
    else:
        ref_run = feed(fork_ref, stepped[cut:], tare=False, index0=cut)
    st = np.array(sorted(m.stamp_ns for m in msgs[cut:] if m.role == "input_wrench" and m.stamp_ns < stop),
                  dtype=np.int64)
    return StepResult(st, _lam_on(st, step_run), _lam_on(st, ref_run), _lam_on(st, clean_run), t_ns, rebuilt)


# ------------------------------------------------------------------------------------------------ output
def _size_str(r: FaultResult) -> str:
    if r.kind in ("ft_zero", "ft_repeat", "ft_nan", "quat_flip", "marker_swap", "duplicate"):
        return ""
    unit = {"ft_spike": "N" if isinstance(r.channel, int) and r.channel < 3 else "N m",
            "ft_saturation": "N" if isinstance(r.channel, int) and r.channel < 3 else "N m",
            "pose_jump": "cm", "ghost_marker": "cm", "stamp_backwards": "ms"}[r.kind]
    v = r.size * (100.0 if unit == "cm" else 1000.0 if unit == "ms" else 1.0)
    return f"{v:g} {unit}"


def _order(results: Sequence[FaultResult]) -> list[FaultResult]:
    return sorted(results, key=lambda r: (KINDS.index(r.kind), str(r.channel), r.n, abs(r.size), r.t_s))


def _clean_str(r: FaultResult, fmt: str) -> str:
    return "" if r.max_dlam_clean_norm is None else format(r.max_dlam_clean_norm, fmt)


def format_table(results: Sequence[FaultResult]) -> str:
    """The per-fault table: fault, size, samples, max |Δλ| (norm; x, y, z), vs clean, tail, published, rejections."""
    head = (f"{'fault':<34} {'size':>9} {'n':>4} {'max|Δλ| N':>10} {'x':>8} {'y':>8} {'z':>8} {'vs clean':>9}"
            f" {'tail':>8} {'pub':>4}  rejections")
    lines = [head, "-" * len(head)]
    for r in _order(results):
        rj = ", ".join(f"{k} {v}" for k, v in r.rejections.items())
        x, y, z = r.max_dlam
        lines.append(f"{r.name:<34} {_size_str(r):>9} {r.n:>4} {r.max_dlam_norm:10.4f} {x:8.4f} {y:8.4f} {z:8.4f}"
                     f" {_clean_str(r, '9.4f'):>9} {r.end_dlam_norm:8.4f} {'yes' if r.published else 'NO':>4}  {rj}")
    return "\n".join(lines)


def format_markdown(results: Sequence[FaultResult]) -> str:
    """The same table in markdown."""
    lines = ["| fault | size | samples | max \\|Δλ\\| N | x | y | z | vs clean run | last 20 ms | published |"
             " rejections |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in _order(results):
        rj = ", ".join(f"{k} {v}" for k, v in r.rejections.items())
        x, y, z = r.max_dlam
        lines.append(f"| {r.name} | {_size_str(r)} | {r.n} | {r.max_dlam_norm:.4f} | {x:.4f} | {y:.4f} | {z:.4f} |"
                     f" {_clean_str(r, '.4f')} | {r.end_dlam_norm:.4f} | {'yes' if r.published else 'no'} | {rj} |")
    return "\n".join(lines)


def _scenario_text(sc: Mapping[str, Any]) -> str:
    c, f = sc["clean"], sc["faulted"]
    return (f"scenario: {sc['faults']} faults ({sc['ft_faults']} F/T, one every {sc['period_s']} s), seed "
            f"{sc['seed']}, vs {c['reference']} from t = {sc['scored_from_s']:.2f} s\n"
            f"  RMSE clean {c['rmse']:.4f} N, faulted {f['rmse']:.4f} N (ratio {sc['rmse_ratio']:.3f}, target "
            f"<= 1.1); max |e| clean {c['max_abs']:.4f} N, faulted {f['max_abs']:.4f} N (target <= 0.5); "
            f"estimates/inputs clean {c['estimates_over_inputs']:.4f}, faulted {f['estimates_over_inputs']:.4f}"
            f" (target >= 0.99); max |Δλ| vs clean {sc['max_dlam']:.4f} N")


def run_one(bag: str | Path, params: str | Path | None = None, *, spacing_s: float = 0.15, seed: int = 0,
            seconds: float | None = None, scenario: bool = True, json_path: str | None = None,
            markdown_path: str | None = None) -> tuple[dict[str, Any], list[str]]:
    """The suite (and the scenario) on one recording, printed; (the results, the missed targets).

    ``spacing_s`` <= 0: the largest of 0.15, 0.1, 0.07, 0.05 s for which the recording is long enough.
    """
    t = time.monotonic()
    # the rates and the markers of the recording decide the burst (3 ms of samples), the 1 s swap, the marker faults
    probe = read_excerpt(bag, params, seconds=2.0)
    kw = suite_shape(probe)
    faults0 = suite_faults(noise_sigma=[0.0] * 6, **kw)
    if spacing_s <= 0:
        length = (probe.end_ns - probe.start_ns) / NS if seconds is None else seconds
        spacing_s = next((sp for sp in (0.15, 0.1, 0.07, 0.05) if suite_seconds(faults0, spacing_s=sp) <= length),
                         0.05)
    seconds = seconds or suite_seconds(faults0, spacing_s=spacing_s)
    ex = read_excerpt(bag, params, seconds=seconds)
    sigma = measured_noise(ex, from_s=ex.tare_window_s)
    suite = run_suite(ex, suite_faults(noise_sigma=sigma, **kw), spacing_s=spacing_s, seed=seed)
    print(f"{bag}: {seconds:.1f} s excerpt, {len(suite.results)} faults {spacing_s} s apart, seed {seed}; "
          f"F/T noise σ = {' '.join(f'{s:.3g}' for s in sigma)}")
    print(format_table(suite.results))
    out: dict[str, Any] = {"bag": str(bag), "seconds": seconds, "seed": seed, "spacing_s": spacing_s,
                           "sigma": suite.sigma, "faults": [asdict(r) for r in suite.results]}
    if scenario:
        sc = run_scenario(ex, seed=seed, clean=suite.clean, shape=kw)
        print(_scenario_text(sc))
        out["scenario"] = sc
    print(f"({time.monotonic() - t:.1f} s)")
    if json_path:
        Path(json_path).write_text(json.dumps(out, indent=1, default=float) + "\n", encoding="utf-8")
    if markdown_path:
        md = format_markdown(suite.results)
        if "scenario" in out:
            md += "\n\n" + _scenario_text(out["scenario"]) + "\n"
        Path(markdown_path).write_text(md + "\n", encoding="utf-8")
    misses = misses_of(suite.results, out.get("scenario"))
    for m in misses:
        print("MISS", m)
    print("all targets met" if not misses else f"{len(misses)} target(s) missed")
    out["misses"] = misses
    return out, misses


def main(argv: Sequence[str] | None = None) -> int:
    """The CLI: the suite's table (and the scenario) on an excerpt of ``BAG``, or on a set of the family."""
    p = argparse.ArgumentParser(prog="python -m flexmanip_estimator.validation.faults",
                                description="Inject issue 20's sensor faults into a bag excerpt; max |Δλ| vs the "
                                            "clean run per fault, and the faulted recording scored vs the truth. "
                                            "Exits 1 when a target is missed.")
    p.add_argument("bag", nargs="?", default=None, help="rosbag2 folder (e.g. bags/vigorous)")
    p.add_argument("--family", default=None, choices=("dev", "heldout", "all"),
                   help="instead of BAG: every recording of this set of the validation family (generated if missing)")
    p.add_argument("--cache", default=None, help="with --family: the recording cache (default out/family)")
    p.add_argument("--params", default=None, help="params file (default <bag>.params.yaml)")
    p.add_argument("--seconds", type=float, default=None,
                   help="excerpt length, s of log time (default: what the suite's faults need)")
    p.add_argument("--seed", type=int, default=0, help="the schedule's seed (order, jitter; the scenario's draws)")
    p.add_argument("--spacing", type=float, default=None,
                   help="s between two faults of the suite (default 0.15; with --family what fits the recording)")
    p.add_argument("--no-scenario", action="store_true", help="only the suite")
    p.add_argument("--json", default=None, metavar="F", help="write the results as JSON")
    p.add_argument("--markdown", default=None, metavar="F", help="write the table as markdown (one BAG)")
    a = p.parse_args(argv)
    if (a.bag is None) == (a.family is None):
        p.error("give a BAG or --family SET")
    if a.family is None:
        _, misses = run_one(a.bag, a.params, spacing_s=0.15 if a.spacing is None else a.spacing, seed=a.seed,
                            seconds=a.seconds, scenario=not a.no_scenario, json_path=a.json,
                            markdown_path=a.markdown)
        return 1 if misses else 0
    from flexmanip_estimator.validation import family

    cache = a.cache or family.DEFAULT_CACHE
    results, failed = [], []
    for d in family.draws(a.family):
        family.generate(d, cache)
        pth = family.paths(d, cache)
        out, misses = run_one(pth["bag"], pth["params"], spacing_s=-1.0 if a.spacing is None else a.spacing,
                              seed=a.seed, seconds=a.seconds, scenario=not a.no_scenario)
        results.append({"name": d.name, **out})
        if misses:
            failed.append(d.name)
    print(f"{len(results) - len(failed)}/{len(results)} recordings meet every fault target"
          + (f"; missing: {', '.join(failed)}" if failed else ""))
    if a.json:
        Path(a.json).write_text(json.dumps(results, indent=1, default=float) + "\n", encoding="utf-8")
    return 1 if failed else 0


def target_of(r: FaultResult) -> float:
    """Issue 20's bound on a fault's max |Δλ| (N): mocap and stamp faults, a single F/T sample, a burst."""
    if not r.kind.startswith("ft_"):
        return TARGET_MOCAP_N
    return TARGET_SINGLE_N if r.n <= 1 else TARGET_BURST_N


def misses_of(results: Sequence[FaultResult], scenario: Mapping[str, Any] | None) -> list[str]:
    """One line per missed target: a fault beyond its bound, not published or costing estimates; the scenario."""
    out = [f"{r.name} {r.size:g}: max |Δλ| {max(r.max_dlam):.4f} N > {target_of(r)} N"
           for r in results if not max(r.max_dlam) <= target_of(r)]
    out += [f"{r.name} {r.size:g}: not published at every faulted stamp" for r in results
            if not r.published and not r.kind.startswith(("stamp_", "duplicate"))]
    out += [f"{r.name} {r.size:g}: {r.missing} estimates lost" for r in results if r.missing]
    if scenario is not None:
        out += [f"scenario: {k} missed" for k, ok in dict(scenario.get("meets", {})).items() if not ok]
    return out


if __name__ == "__main__":
    sys.exit(main())

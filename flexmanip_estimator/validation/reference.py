"""Reference outputs of the estimator: every input message's outcome, recorded once and checked bit for bit.

``record(bag, params)`` replays a bag through a fresh :class:`~flexmanip_estimator.estimation.estimator.Estimator`
with :func:`flexmanip_estimator.replay.run.run_replay` itself (the same reader, ``convert_any`` + ``dispatch``,
log-time order, the same tare call), the estimator wrapped in a recorder that notes, for every message
handed to it: its role (pose / twist / markers / wrench), its header stamp, the outcome (an estimate, a
rejection's reason, or none) and, for an estimate, λ (3,) world, (a, b), (ȧ, ḃ) and cond; at the end the
estimator's ``health().counters``. Messages the converters cannot read reach no estimator (as in the
node); they are counted per role (``unreadable``: the bag's declared count minus the messages handed
over), not placed in the sequence.

``save`` / ``load``: a compressed ``.npz`` (arrays only, no pickles; ``meta`` as JSON). ``compare(ref,
new)`` -> :class:`Report`: the same messages, the same outcome per message, λ within ``tol_n`` (N) and
(a, b) within ``tol_ab`` (m). A differing outcome fails unless it is named in ``allowed``
(``{(recording, stamp_ns, role): reason}``: e.g. a χ² gate decision flipped by the last bit).

    python -m flexmanip_estimator.validation.reference record --out test/data/reference bundled dev
    python -m flexmanip_estimator.validation.reference check --ref test/data/reference bundled dev

``bundled``: ``bags/{gentle,vigorous,occluded_noisy}`` with ``bags/<name>.params.yaml``, tare window 0.5 s
(the replay CLI's default). ``dev``: the 12 dev recordings of the validation family
(:mod:`flexmanip_estimator.validation.family`, generated into its cache, ``out/family/`` by default, if
missing), tare window 0 (as the scorer, ``make validate-dev``). No ROS import here.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import shlex
import sys
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from flexmanip_estimator.estimation.interface import Input, Reason, Rejection

REPO = Path(__file__).resolve().parents[2]
BUNDLED = ("gentle", "vigorous", "occluded_noisy")
BUNDLED_TARE_S = 0.5  # flexmanip-replay's default --tare-window
FAMILY_TARE_S = 0.0   # the validation scorer's
ROLES: tuple[str, ...] = tuple(i.value for i in Input)  # pose, twist, markers, wrench
NONE, ESTIMATE = "none", "estimate"
FORMAT = 1
TOL_N = 1e-9   # N, λ per axis
TOL_AB = 1e-9  # m, (a, b)
MAX_LISTED = 20

#: an excused outcome difference: (recording name, header stamp ns, role) -> why
Allowed = Mapping[tuple[str, int, str], str]


# ------------------------------------------------------------------------------------------------ record
class _Recorder:
    """The estimator as run_replay sees it; notes every call's input and outcome (the rest delegated).

    An exception raised by the estimator is recorded as the outcome ``exception:<Type>`` and handed to the
    replay as an ``internal_error`` Rejection (the node's outermost guard), so one sample costs one sample.
    """

    def __init__(self, est: Any) -> None:
        self._est = est
        self.role: list[int] = []
        self.stamp: list[int] = []
        self.outcome: list[str] = []
        self.est_stamp: list[int] = []
        self.lam: list[Any] = []
        self.ab: list[Any] = []
        self.ab_dot: list[Any] = []
        self.cond: list[float] = []

    def __getattr__(self, name: str) -> Any:
        return getattr(self._est, name)

    def _call(self, role: int, stamp: int, fn: Any, *args: Any) -> Any:
        self.role.append(role)
        self.stamp.append(int(stamp))
        try:
            res = fn(*args)
        except Exception as exc:  # recorded, not fatal: a rewrite must not raise where the reference did not
            self.outcome.append(f"exception:{type(exc).__name__}")
            return Rejection(int(stamp), Reason.INTERNAL_ERROR, str(exc), Input(ROLES[role]))
        if res is None:
            self.outcome.append(NONE)
        elif isinstance(res, Rejection) or not hasattr(res, "lam"):
            self.outcome.append(str(getattr(res, "reason", "unknown")))
        else:
            self.outcome.append(ESTIMATE)
            self.est_stamp.append(int(res.stamp_ns))
            self.lam.append(np.array(res.lam, dtype=np.float64).reshape(3))
            self.ab.append(np.array(getattr(res, "ab", (np.nan, np.nan)), dtype=np.float64).reshape(2))
            self.ab_dot.append(np.array(getattr(res, "ab_dot", (np.nan, np.nan)), dtype=np.float64).reshape(2))
            self.cond.append(float(getattr(res, "cond", np.nan)))
        return res

    def on_pose(self, stamp_ns: int, position: Any, quat: Any, frame_id: str | None = None) -> Any:
        """Pose, recorded."""
        return self._call(0, stamp_ns, self._est.on_pose, stamp_ns, position, quat, frame_id)

    def on_twist(self, stamp_ns: int, frame_id: str, linear: Any, angular: Any) -> Any:
        """Twist, recorded."""
        return self._call(1, stamp_ns, self._est.on_twist, stamp_ns, frame_id, linear, angular)

    def on_markers(self, stamp_ns: int, points: Any, frame_id: str | None = None) -> Any:
        """Markers, recorded."""
        return self._call(2, stamp_ns, self._est.on_markers, stamp_ns, points, frame_id)

    def on_wrench(self, stamp_ns: int, frame_id: str, force: Any, torque: Any) -> Any:
        """Input wrench, recorded."""
        return self._call(3, stamp_ns, self._est.on_wrench, stamp_ns, frame_id, force, torque)


def _names_codes(values: Sequence[str], first: Sequence[str] = ()) -> tuple[np.ndarray, np.ndarray]:
    names = list(first)
    index = {n: i for i, n in enumerate(names)}
    codes = np.empty(len(values), dtype=np.int16)
    for k, v in enumerate(values):
        if v not in index:
            index[v] = len(names)
            names.append(v)
        codes[k] = index[v]
    return np.array(names, dtype=str), codes


def record(bag: str | Path, params: Mapping[str, Any], *, tare_window_s: float = BUNDLED_TARE_S,
           name: str | None = None) -> dict[str, np.ndarray]:
    """Replay ``bag`` through a fresh Estimator (``run_replay``'s feed path) -> the reference arrays.

    Keys: ``name`` (0-d str), ``role`` (n,) int codes into ``role_names``, ``stamp`` (n,) int64 header ns,
    ``outcome`` (n,) int codes into ``outcome_names`` (``none``, ``estimate``, then the reasons seen), and per
    estimate (m rows, in feed order): ``est_stamp`` int64, ``lam`` (m, 3), ``ab`` (m, 2), ``ab_dot`` (m, 2),
    ``cond`` (m,) float64; ``unreadable`` (4,) per role; ``counter_names`` / ``counter_values`` (the final
    ``health().counters``); ``tare_window_s``.
    """
    from flexmanip_estimator.replay.run import make_estimator, run_replay
    from flexmanip_estimator.rig import RigParams

    rec = _Recorder(make_estimator(RigParams.from_params(params), params))
    data = run_replay(bag, params, tare_window_s=tare_window_s, estimators={"model": rec})
    role = np.asarray(rec.role, dtype=np.uint8)
    bag_role = {"pose": "pose", "twist": "twist", "markers": "markers", "wrench": "input_wrench"}
    unreadable = np.array([int(data.info.counts.get(bag_role[r], 0)) - int(np.count_nonzero(role == k))
                           for k, r in enumerate(ROLES)], dtype=np.int64)
    outcome_names, outcome = _names_codes(rec.outcome, (NONE, ESTIMATE))
    counters = {str(k): int(v) for k, v in rec._est.health().counters.items()}
    return {
        "format": np.array(FORMAT),
        "name": np.array(name if name is not None else Path(bag).name),
        "tare_window_s": np.array(float(tare_window_s)),
        "role_names": np.array(ROLES, dtype=str), "role": role,
        "stamp": np.asarray(rec.stamp, dtype=np.int64),
        "outcome_names": outcome_names, "outcome": outcome,
        "est_stamp": np.asarray(rec.est_stamp, dtype=np.int64),
        "lam": np.asarray(rec.lam, dtype=np.float64).reshape(-1, 3),
        "ab": np.asarray(rec.ab, dtype=np.float64).reshape(-1, 2),
        "ab_dot": np.asarray(rec.ab_dot, dtype=np.float64).reshape(-1, 2),
        "cond": np.asarray(rec.cond, dtype=np.float64).reshape(-1),
        "unreadable": unreadable,
        "counter_names": np.array(list(counters), dtype=str),
        "counter_values": np.array(list(counters.values()), dtype=np.int64),
    }


def save(path: str | Path, rec: Mapping[str, np.ndarray], meta: Mapping[str, Any]) -> None:
    """Write ``rec`` and ``meta`` (JSON, key ``meta``) as a compressed ``.npz``."""
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    arrays: dict[str, Any] = {k: np.asarray(v) for k, v in rec.items() if k != "meta"}
    arrays["meta"] = np.array(json.dumps(dict(meta), sort_keys=True))
    np.savez_compressed(path, **arrays)


def load(path: str | Path) -> dict[str, Any]:
    """A saved recording: its arrays, and ``meta`` as a dict."""
    with np.load(path, allow_pickle=False) as z:
        out: dict[str, Any] = {k: z[k] for k in z.files}
    out["meta"] = json.loads(str(out["meta"])) if "meta" in out else {}
    return out


# ------------------------------------------------------------------------------------------------ compare
@dataclass
class Diff:
    """One differing message."""

    index: int
    role: str
    stamp_ns: int
    ref: str
    new: str
    dlam: float | None = None   # max |Δλ| over the axes, N (both estimates)
    dab: float | None = None    # max |Δ(a, b)|, m
    allowed: str | None = None  # why an outcome difference is excused

    def line(self) -> str:
        """One line of the report."""
        s = f"  #{self.index} {self.role} stamp {self.stamp_ns}: ref {self.ref} vs new {self.new}"
        if self.dlam is not None:
            s += f", |Δλ| {self.dlam:.3e} N, |Δab| {self.dab:.3e} m"
        if self.allowed is not None:
            s += f" (allowed: {self.allowed})"
        return s


@dataclass
class Report:
    """What :func:`compare` found; ``ok`` when the new outputs match the reference."""

    name: str
    n_ref: int
    n_new: int
    estimates: int = 0                 # messages where both have an estimate
    sequence_mismatch: int | None = None  # first index where (role, stamp) differ, or the shorter length
    outcome_mismatches: int = 0        # not allowed
    allowed_flips: int = 0
    lam_exceed: int = 0                # estimates with some |Δλ| > tol_n
    ab_exceed: int = 0
    max_dlam: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    max_dab: list[float] = field(default_factory=lambda: [0.0, 0.0])
    max_dab_dot: list[float] = field(default_factory=lambda: [0.0, 0.0])
    max_dcond: float = 0.0
    est_stamp_mismatches: int = 0
    counters: dict[str, tuple[int | None, int | None]] = field(default_factory=dict)  # differing: (ref, new)
    unreadable: tuple[list[int], list[int]] | None = None  # (ref, new) when they differ
    diffs: list[Diff] = field(default_factory=list)        # sorted by index (all of them)
    tol_n: float = TOL_N
    tol_ab: float = TOL_AB

    @property
    def ok(self) -> bool:
        """Same messages, same outcomes (but the allowed ones), λ and (a, b) within tolerance, same counters."""
        return (self.n_ref == self.n_new and self.sequence_mismatch is None and self.outcome_mismatches == 0
                and self.lam_exceed == 0 and self.ab_exceed == 0 and self.est_stamp_mismatches == 0
                and not self.counters and self.unreadable is None)

    def summary(self) -> str:
        """One line: the recording, max |Δλ| per axis, the mismatches, OK / FAIL."""
        s = (f"{self.name}: {self.n_ref} msgs, {self.estimates} estimates, max|Δλ| x/y/z "
             + "/".join(f"{x:.1e}" for x in self.max_dlam) + " N, max|Δab| "
             + "/".join(f"{x:.1e}" for x in self.max_dab) + f" m, outcome mismatches {self.outcome_mismatches}")
        if self.allowed_flips:
            s += f" (+{self.allowed_flips} allowed)"
        if self.lam_exceed or self.ab_exceed:
            s += f", beyond tol: λ {self.lam_exceed}, ab {self.ab_exceed}"
        if self.n_ref != self.n_new or self.sequence_mismatch is not None:
            s += f", messages differ (ref {self.n_ref}, new {self.n_new}, first at #{self.sequence_mismatch})"
        if self.est_stamp_mismatches:
            s += f", estimate stamps differ {self.est_stamp_mismatches}"
        if self.counters:
            s += f", counters differ {len(self.counters)}"
        if self.unreadable is not None:
            s += f", unreadable ref {self.unreadable[0]} new {self.unreadable[1]}"
        return s + (" OK" if self.ok else " FAIL")

    def __str__(self) -> str:
        lines = [self.summary()]
        if self.diffs:
            lines.append(f" first {min(MAX_LISTED, len(self.diffs))} of {len(self.diffs)} differing messages:")
            lines += [d.line() for d in self.diffs[:MAX_LISTED]]
        for k, (a, b) in sorted(self.counters.items()):
            lines.append(f"  counter {k}: ref {a} vs new {b}")
        lines.append(f" max|Δ(ȧ, ḃ)| {'/'.join(f'{x:.1e}' for x in self.max_dab_dot)} m/s, "
                     f"max|Δcond| {self.max_dcond:.1e} (reported, not judged)")
        return "\n".join(lines)


def _absdiff(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """|a - b| with NaN = NaN (and equal infinities) as 0, one NaN as inf."""
    with np.errstate(invalid="ignore"):
        d = np.abs(a - b)
    same = (a == b) | (np.isnan(a) & np.isnan(b))
    d = np.where(same, 0.0, d)
    return np.where(np.isnan(d), np.inf, d)


def _allowed_map(allowed: Allowed | Iterable[Sequence[Any]] | None) -> dict[tuple[str, int, str], str]:
    if allowed is None:
        return {}
    if isinstance(allowed, Mapping):
        return {(str(k[0]), int(k[1]), str(k[2])): str(v) for k, v in allowed.items()}
    out = {}
    for it in allowed:
        item: Sequence[Any] = it
        if len(item) != 4:
            raise ValueError(f"allowed entry {item!r}: expected (recording, stamp_ns, role, reason)")
        out[(str(item[0]), int(item[1]), str(item[2]))] = str(item[3])
    return out


def compare(ref: Mapping[str, Any], new: Mapping[str, Any], *, tol_n: float = TOL_N, tol_ab: float = TOL_AB,
            allowed: Allowed | Iterable[Sequence[Any]] | None = None, name: str | None = None) -> Report:
    """Compare a recording with its reference (both as :func:`record` / :func:`load` return them).

    ``allowed``: outcome differences to excuse, ``{(recording, stamp_ns, role): reason}`` (or 4-tuples);
    ``name`` the recording's name for that lookup (default the reference's ``name``).
    """
    name = str(ref["name"]) if name is None else name
    ok_flips = _allowed_map(allowed)
    rroles, nroles = np.asarray(ref["role_names"]).tolist(), np.asarray(new["role_names"]).tolist()
    r_role = np.array([rroles[i] for i in np.asarray(ref["role"])], dtype=str)
    n_role = np.array([nroles[i] for i in np.asarray(new["role"])], dtype=str)
    r_names, n_names = np.asarray(ref["outcome_names"]), np.asarray(new["outcome_names"])
    r_out = r_names[np.asarray(ref["outcome"], dtype=np.int64)] if len(ref["outcome"]) else np.array([], str)
    n_out = n_names[np.asarray(new["outcome"], dtype=np.int64)] if len(new["outcome"]) else np.array([], str)
    r_st, n_st = np.asarray(ref["stamp"], dtype=np.int64), np.asarray(new["stamp"], dtype=np.int64)
    rep = Report(name=name, n_ref=len(r_st), n_new=len(n_st), tol_n=tol_n, tol_ab=tol_ab)
    n = min(rep.n_ref, rep.n_new)
    same_msg = (r_role[:n] == n_role[:n]) & (r_st[:n] == n_st[:n])
    if not same_msg.all():
        rep.sequence_mismatch = int(np.flatnonzero(~same_msg)[0])
        n = rep.sequence_mismatch   # outcomes are compared only over the common prefix
    elif rep.n_ref != rep.n_new:
        rep.sequence_mismatch = n
    r_est, n_est = r_out == ESTIMATE, n_out == ESTIMATE
    r_pos, n_pos = np.cumsum(r_est) - 1, np.cumsum(n_est) - 1  # row of each estimate in the per-estimate arrays
    diffs: list[Diff] = []
    for i in np.flatnonzero(r_out[:n] != n_out[:n]):
        d = Diff(int(i), str(r_role[i]), int(r_st[i]), str(r_out[i]), str(n_out[i]))
        d.allowed = ok_flips.get((name, d.stamp_ns, d.role))
        if d.allowed is None:
            rep.outcome_mismatches += 1
        else:
            rep.allowed_flips += 1
        diffs.append(d)
    both = np.flatnonzero(r_est[:n] & n_est[:n])
    rep.estimates = len(both)
    if len(both):
        ri, ni = r_pos[both], n_pos[both]
        dl = _absdiff(np.asarray(ref["lam"])[ri], np.asarray(new["lam"])[ni])
        da = _absdiff(np.asarray(ref["ab"])[ri], np.asarray(new["ab"])[ni])
        dd = _absdiff(np.asarray(ref["ab_dot"])[ri], np.asarray(new["ab_dot"])[ni])
        dc = _absdiff(np.asarray(ref["cond"])[ri], np.asarray(new["cond"])[ni])
        rep.max_dlam = [float(x) for x in dl.max(axis=0)]
        rep.max_dab = [float(x) for x in da.max(axis=0)]
        rep.max_dab_dot = [float(x) for x in dd.max(axis=0)]
        rep.max_dcond = float(dc.max())
        rep.est_stamp_mismatches = int(np.count_nonzero(np.asarray(ref["est_stamp"])[ri]
                                                        != np.asarray(new["est_stamp"])[ni]))
        bad_l, bad_a = (dl > tol_n).any(axis=1), (da > tol_ab).any(axis=1)
        rep.lam_exceed, rep.ab_exceed = int(bad_l.sum()), int(bad_a.sum())
        for k in np.flatnonzero(bad_l | bad_a):
            j = int(both[k])
            diffs.append(Diff(j, str(r_role[j]), int(r_st[j]), ESTIMATE, ESTIMATE, float(dl[k].max()),
                              float(da[k].max())))
    rep.diffs = sorted(diffs, key=lambda d: d.index)
    rc = dict(zip(np.asarray(ref["counter_names"]).tolist(), np.asarray(ref["counter_values"]).tolist(),
                  strict=True))
    nc = dict(zip(np.asarray(new["counter_names"]).tolist(), np.asarray(new["counter_values"]).tolist(),
                  strict=True))
    # a counter added after the reference was made (a new rejection reason) must be 0 there: absent = 0
    rep.counters = {k: (rc.get(k), nc.get(k)) for k in sorted(set(rc) | set(nc))
                    if rc.get(k, 0) != nc.get(k, 0)}
    ru, nu = np.asarray(ref["unreadable"]).tolist(), np.asarray(new["unreadable"]).tolist()
    if ru != nu:
        rep.unreadable = (ru, nu)
    return rep


# ------------------------------------------------------------------------------------------------ recordings
@dataclass
class Recording:
    """One recording of the reference set: its bag, params file and tare window."""

    name: str
    set: str
    bag: Path
    params: Path
    tare_window_s: float


def recordings(sets: Sequence[str], *, cache: str | Path | None = None, generate: bool = True,
               only: Sequence[str] | None = None) -> list[Recording]:
    """The recordings of ``sets`` (``bundled``, ``dev``); the dev ones generated into ``cache`` if missing."""
    out: list[Recording] = []
    if "bundled" in sets:
        for b in BUNDLED:
            if not only or b in only:
                out.append(Recording(b, "bundled", REPO / "bags" / b, REPO / "bags" / f"{b}.params.yaml",
                                     BUNDLED_TARE_S))
    if "dev" in sets:
        from flexmanip_estimator.validation import family

        cdir = Path(cache) if cache is not None else family.DEFAULT_CACHE
        for d in family.draws("dev"):
            if only and d.name not in only:
                continue
            if generate:
                family.generate(d, cdir)   # cached: a no-op (params file refreshed) when it is there
            p = family.paths(d, cdir)
            out.append(Recording(d.name, "dev", p["bag"], p["params"], FAMILY_TARE_S))
    return out


def record_one(r: Recording) -> dict[str, np.ndarray]:
    """:func:`record` of one reference recording with its params file."""
    from flexmanip_estimator.params import load_params_file

    return record(r.bag, load_params_file(r.params), tare_window_s=r.tare_window_s, name=r.name)


def code_commit() -> str:
    """The commit of the code: ``$FLEXMANIP_COMMIT``, else HEAD's hash read from the repository's files.

    The Makefile passes ``git describe --dirty``; the package starts no process but the node, so without it
    there is no dirty flag.
    """
    env = os.environ.get("FLEXMANIP_COMMIT")
    if env:
        return env
    try:
        git = REPO / ".git"
        if git.is_file():  # a worktree: "gitdir: <path>"
            git = Path(git.read_text().split(":", 1)[1].strip())
        head = (git / "HEAD").read_text().strip()
        if not head.startswith("ref: "):
            return head
        ref = head[5:]
        common = Path((git / "commondir").read_text().strip()) if (git / "commondir").exists() else git
        common = common if common.is_absolute() else git / common
        for base in (git, common):
            if (base / ref).exists():
                return (base / ref).read_text().strip()
        for line in (common / "packed-refs").read_text().splitlines():
            if line.endswith(" " + ref):
                return line.split()[0]
    except (OSError, IndexError):
        pass
    return "unknown"


def _rel(path: Path) -> str:
    """``path`` relative to the repository (as given, or with symlinks resolved), else folder and key only.

    A recording cache outside the repository is named by its folder and key, so that the committed README
    names no machine path.
    """
    for p in (Path(path).absolute(), Path(path).resolve()):
        try:
            return str(p.relative_to(REPO))
        except ValueError:
            pass
    return str(Path(Path(path).parent.name) / Path(path).name)


def _meta(command: str, r: Recording, seconds: float) -> dict[str, Any]:
    bag = _rel(r.bag)
    return {"commit": code_commit(), "command": command,
            "date": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
            "numpy": np.__version__, "python": platform.python_version(), "platform": platform.platform(),
            "recording": r.name, "set": r.set, "bag": bag, "tare_window_s": r.tare_window_s,
            "record_seconds": round(seconds, 2)}


_README = """# Reference outputs of the estimator

Written by `{command}`
at {date} from commit `{commit}` (numpy {numpy}, Python {python}).

Each `<name>.npz` is one recording replayed through a fresh `Estimator` by
`flexmanip_estimator.validation.reference.record` (the replay's own `run_replay`: CDR through
`convert_any` + `dispatch`, log-time order): for every input message handed to the estimator its role,
header stamp and outcome (estimate / rejection reason / none), for every estimate λ (3,) world N,
(a, b) m, (ȧ, ḃ) m/s, cond (float64, all of them), and the final `health().counters`; `meta` (JSON) says
commit, command, date, versions. Load with `reference.load(path)`.

| file | set | bag | tare window s | messages | estimates | size |
|---|---|---|---|---|---|---|
{rows}

Check: `python -m flexmanip_estimator.validation.reference check --ref {out} bundled dev` (`make reference-check`);
λ must agree to 1e-9 N per axis, (a, b) to 1e-9 m, every outcome and counter exactly. Regenerate
(`make reference-record`) only in the commit of a change that moves λ, saying in it by how much and why.
"""


def _cmd_record(a: argparse.Namespace, command: str) -> int:
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    meta: dict[str, Any] = {}
    for r in recordings(a.sets, cache=a.cache, only=a.only):
        t0 = time.perf_counter()
        rec = record_one(r)
        dt = time.perf_counter() - t0
        meta = _meta(command, r, dt)
        path = out / f"{r.name}.npz"
        save(path, rec, meta)
        n_est = len(rec["lam"])
        print(f"{r.name}: {len(rec['stamp'])} msgs, {n_est} estimates, {dt:.1f} s -> {path} "
              f"({path.stat().st_size / 1e6:.2f} MB)", flush=True)
        rows.append(f"| {path.name} | {r.set} | {meta['bag']} | {r.tare_window_s:g} | {len(rec['stamp'])} | "
                    f"{n_est} | {path.stat().st_size / 1e6:.2f} MB |")
    if not rows:
        print("reference: nothing selected", file=sys.stderr)
        return 2
    (out / "README.md").write_text(_README.format(rows="\n".join(rows), out=a.out, **meta), encoding="utf-8")
    return 0


def load_allowed(path: str | Path) -> dict[tuple[str, int, str], str]:
    """An allowed-flips file: YAML/JSON list of ``{recording, stamp_ns, role, reason}``."""
    import yaml

    items = yaml.safe_load(Path(path).read_text(encoding="utf-8")) or []
    return _allowed_map([(it["recording"], it["stamp_ns"], it["role"], it["reason"]) for it in items])


def _cmd_check(a: argparse.Namespace) -> int:
    allowed = load_allowed(a.allowed) if a.allowed else {}
    bad = 0
    n = 0
    for r in recordings(a.sets, cache=a.cache, only=a.only):
        n += 1
        path = Path(a.ref) / f"{r.name}.npz"
        if not path.exists():
            print(f"{r.name}: no reference {path} FAIL")
            bad += 1
            continue
        t0 = time.perf_counter()
        ref = load(path)
        rep = compare(ref, record_one(r), allowed=allowed)
        dt = time.perf_counter() - t0
        print((str(rep) if (not rep.ok or a.verbose) else rep.summary()) + f" [{dt:.1f} s]", flush=True)
        was = ref["meta"].get("bag")
        if was and Path(was).name != r.bag.name:
            print(f"  note: the reference was recorded from {was}, this is {_rel(r.bag)}: another recording key "
                  "(the simulator's source or the draw changed)")
        bad += not rep.ok
    if n == 0:
        print("reference: nothing selected", file=sys.stderr)
        return 2
    print(f"reference check: {n - bad}/{n} recordings match")
    return 1 if bad else 0


def main(argv: Sequence[str] | None = None) -> int:
    """``record --out DIR [bundled] [dev]`` / ``check --ref DIR [bundled] [dev]``; the exit code."""
    p = argparse.ArgumentParser(prog="python -m flexmanip_estimator.validation.reference",
                                description="Record or check the estimator's reference outputs.")
    sub = p.add_subparsers(dest="cmd", required=True)
    for cmd, flag in (("record", "--out"), ("check", "--ref")):
        s = sub.add_parser(cmd)
        s.add_argument(flag, required=True, metavar="DIR")
        s.add_argument("sets", nargs="*", choices=("bundled", "dev"), default=None,
                       help="bundled bags and/or the dev recordings of the family (default both)")
        s.add_argument("--cache", default=None, help="the family's recording cache (default out/family)")
        s.add_argument("--only", nargs="*", default=None, metavar="NAME", help="only these (gentle, f00, ...)")
        if cmd == "check":
            s.add_argument("--allowed", default=None, metavar="FILE",
                           help="excused outcome flips: YAML list of {recording, stamp_ns, role, reason}")
            s.add_argument("-v", "--verbose", action="store_true", help="the differing messages of passing ones too")
    a = p.parse_args(argv)
    a.sets = a.sets or ["bundled", "dev"]
    command = "python -m flexmanip_estimator.validation.reference " + shlex.join(
        list(sys.argv[1:] if argv is None else argv))
    return _cmd_record(a, command) if a.cmd == "record" else _cmd_check(a)


if __name__ == "__main__":
    sys.exit(main())

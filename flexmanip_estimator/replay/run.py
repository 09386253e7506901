"""Offline replay run: a bag -> the node's Estimator (and the naive baseline) -> :class:`ReplayData`.

The messages are fed in log-time order through the same functions as in the node: the bag's CDR
bytes are read by :func:`flexmanip_estimator.io.feed.convert_any` (the node's ``raw=True`` path;
rosbags' deserializer is the fallback for anything that is not plain CDR) and handed over by
:func:`flexmanip_estimator.io.feed.dispatch`; ``tare`` as the node's ``~/tare``.
The measured and true contact wrenches are only collected; they never reach an estimator. No ROS import here.

Tare: the bundled bags start hands-off with a constant bias on the input F/T.
With ``tare_window_s > 0`` the replay calls ``Estimator.tare(tare_window_s)``
just before the first input wrench, as a user calling the node's ``~/tare``
service at the start of a run. The bias is unknown until the window has passed,
so the error statistics are taken over estimates stamped at or after
``first wrench + tare_window_s`` (``scored_from_s`` in the report).
"""

from __future__ import annotations

import struct
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from flexmanip_estimator.estimation.interface import ContactEstimator, Input, Reason, Rejection
from flexmanip_estimator.io.convert import MessageError
from flexmanip_estimator.io.feed import convert_any, dispatch
from flexmanip_estimator.replay.bag import REQUIRED_ROLES, BagInfo, BagReader, role_topics
from flexmanip_estimator.replay.progress import Progress
from flexmanip_estimator.replay.types import ReplayData, ReplayError, Series, Track
from flexmanip_estimator.rig import RigParams

EstimatorFactory = Callable[[RigParams, Mapping[str, Any]], ContactEstimator]
_INPUT_OF = {"pose": Input.POSE, "twist": Input.TWIST, "markers": Input.MARKERS, "input_wrench": Input.WRENCH,
             "measured": Input.WRENCH, "truth": Input.WRENCH}
_ROLE_OF = {Input.POSE: "pose", Input.TWIST: "twist", Input.MARKERS: "markers", Input.WRENCH: "input_wrench"}


def make_estimator(rig: RigParams, params: Mapping[str, Any]) -> ContactEstimator:
    """The node's Estimator, built exactly as the node builds it."""
    try:
        from flexmanip_estimator.estimation.estimator import Estimator
    except ImportError as exc:
        raise ReplayError(f"the estimator is not available: {exc}") from None
    try:
        return Estimator(rig, params)
    except (ValueError, TypeError, KeyError) as exc:
        raise ReplayError(f"bad params for the estimator: {' '.join(str(exc).split())}") from None


def make_baseline(rig: RigParams, params: Mapping[str, Any], **kw: Any) -> ContactEstimator:
    """The naive rigid-body baseline (:mod:`flexmanip_estimator.baselines.naive`)."""
    from flexmanip_estimator.baselines.naive import NaiveEstimator

    return NaiveEstimator(rig, params, **kw)


def make_fit(rig: RigParams, params: Mapping[str, Any]) -> ContactEstimator:
    """The per-sample marker fit baseline (:mod:`flexmanip_estimator.baselines.fit`)."""
    from flexmanip_estimator.baselines.fit import FitEstimator

    try:
        return FitEstimator(rig, params)
    except (ValueError, TypeError, KeyError) as exc:
        raise ReplayError(f"bad params for the fit baseline: {' '.join(str(exc).split())}") from None


def run_replay(bag: str | Path, params: Mapping[str, Any], *, params_path: str = "",
               tare_window_s: float = 0.5, until_s: float | None = None,
               estimators: Mapping[str, ContactEstimator] | None = None, baseline: bool = True,
               baseline_kw: Mapping[str, Any] | None = None, measured_topic: str | None = None,
               truth_topic: str | None = None, progress: bool | Callable[[BagInfo], bool] = False,
               fit: bool = False) -> ReplayData:
    """Replay ``bag`` through the Estimator (``model``), the naive baseline (``naive``), the fit baseline (``fit``).

    ``baseline`` / ``fit``: whether to run the naive / the per-sample marker fit baseline.

    ``estimators`` overrides the set (name -> object with the on_* interface).
    ``until_s`` stops after that many seconds of log time from the bag start.
    ``progress``: a bar on stderr; or a function of the bag's :class:`BagInfo` that says whether (the bag is
    opened once).
    Raises :class:`BagError` for bag problems, :class:`ReplayError` otherwise.
    """
    t_wall = time.monotonic()
    rig = RigParams.from_params(params)
    topics = role_topics(params, measured_topic, truth_topic)
    from flexmanip_estimator.model.rotations import unit_quat_to_matrix  # closed form, cheaper than scipy per call

    with BagReader(bag, topics) as reader:
        info = reader.info(REQUIRED_ROLES)  # a bad bag is said before the estimator (and its kernels) is loaded
        if callable(progress):
            progress = progress(info)
        if estimators is None:
            estimators = {"model": make_estimator(rig, params)}
            if baseline:
                estimators = {**estimators, "naive": make_baseline(rig, params, **dict(baseline_kw or {}))}
            if fit:
                estimators = {**estimators, "fit": make_fit(rig, params)}
        tracks = {name: Track(name) for name in estimators}
        ests = list(estimators.items())
        stop_ns = None if until_s is None else info.start_ns + round(until_s * 1e9)
        roles = tuple(r for r in ("pose", "twist", "markers", "input_wrench", "measured", "truth")
                      if r in info.topics)
        # the measured and true wrenches reach no estimator: their records are kept and read in bulk at the end
        refs: dict[str, list[bytes]] = {"measured": [], "truth": []}
        total_s = info.duration_s if stop_ns is None else min(info.duration_s, until_s or 0.0)
        bar = Progress(total_s, bool(progress))
        R = None
        inputs = 0
        first_ns: int | None = None
        tare_ns = round(tare_window_s * 1e9)
        raw_sum = np.zeros(6)
        raw_n = 0
        model_name = next(iter(estimators))
        # per model estimate: its stamp, the body rotation then and τ; rotated to world in one call at the end
        f_st: list[int] = []
        f_R: list[np.ndarray] = []
        f_tau: list[np.ndarray] = []
        adds = [(est, tracks[name].add, name == model_name) for name, est in ests]
        mocap = {"pose": Input.POSE, "twist": Input.TWIST, "markers": Input.MARKERS}
        n_msg = 0

        def fallback(inp: Input, data: bytes) -> Any:
            return reader.deserialize(data, _ROLE_OF[inp])

        for role, log_ns, data in reader.raw_messages(roles, stop_ns=stop_ns):
            n_msg += 1
            if n_msg % 2000 == 0:
                bar.update((log_ns - info.start_ns) * 1e-9)
            if role == "input_wrench":
                try:
                    c = convert_any(Input.WRENCH, data, fallback)
                except MessageError as exc:  # reaches no estimator (as in the node): a bad_message of each
                    inputs += 1
                    for _, add, _ in adds:
                        add(Rejection(0, Reason.BAD_MESSAGE, str(exc), Input.WRENCH))
                    continue
                st = c[0]  # for the tare window and Fig. 5
                if first_ns is None:
                    first_ns = st
                    if tare_window_s > 0:
                        for _, est in ests:
                            est.tare(tare_window_s)
                if tare_window_s > 0 and st - first_ns < tare_ns:
                    raw_sum[:3] += c[2]
                    raw_sum[3:] += c[3]
                    raw_n += 1
                inputs += 1
                for est, add, is_model in adds:
                    res = est.on_wrench(c[0], c[1], c[2], c[3])  # feed.dispatch of a wrench
                    if res is None:  # not for a wrench (the protocol)
                        continue
                    add(res)
                    if is_model and R is not None and not isinstance(res, Rejection):
                        f_st.append(st)
                        f_R.append(R)
                        f_tau.append(res.tau)
            elif role in mocap:
                inp = mocap[role]
                try:
                    c = convert_any(inp, data, fallback)
                except MessageError:  # reaches no estimator (as in the node)
                    continue
                for _, est in ests:
                    dispatch(est, inp, c)
                if role == "pose":
                    quat = np.asarray(c[3], dtype=float)
                    n = float(np.linalg.norm(quat))
                    if 0.5 < n < 1.5:  # a bad quaternion is the estimator's business; keep the last R
                        R = unit_quat_to_matrix(quat / n)
            else:
                refs[role].append(data)
        bar.close()
        measured = _wrench_series(refs["measured"], fallback) if "measured" in info.topics else None
        truth = _wrench_series(refs["truth"], fallback) if "truth" in info.topics else None
    fin, tin = _rotated(f_st, f_R, f_tau)
    for name, est in ests:
        tracks[name].finish()
        tracks[name].bias = [float(b) for b in est.tare_bias]
        tracks[name].counters = {str(k): int(v) for k, v in est.counters.items()}
    return ReplayData(
        info=info, params_path=params_path, inputs=inputs, first_wrench_ns=first_ns,
        tare_window_s=max(0.0, tare_window_s), input_force=fin, input_torque=tin,
        input_raw_mean=(raw_sum / raw_n).tolist() if raw_n else None, measured=measured, truth=truth,
        tracks=tracks, wall_s=time.monotonic() - t_wall, stop_ns=stop_ns)


def _rotated(stamps: list[int], rots: list[np.ndarray], taus: list[np.ndarray]) -> tuple[Series, Series]:
    """The input force and torque at the body origin in world axes: ``R @ τ[:3]``, ``R @ τ[3:]`` per estimate.

    One stacked matmul: the same products as one ``R @ v`` per sample (the same numbers, bit for bit).
    """
    st = np.asarray(stamps, dtype=np.int64).reshape(-1)
    if not stamps:
        return Series(st, np.zeros((0, 3))), Series(st.copy(), np.zeros((0, 3)))
    Rs = np.stack(rots)
    tau = np.stack([np.asarray(t, dtype=float) for t in taus])
    f = np.matmul(Rs, np.ascontiguousarray(tau[:, :3])[:, :, None])[:, :, 0]
    m = np.matmul(Rs, np.ascontiguousarray(tau[:, 3:])[:, :, None])[:, :, 0]
    return Series(st, np.ascontiguousarray(f)), Series(st.copy(), np.ascontiguousarray(m))


def _wrench_series(records: list[bytes], fallback: Callable[[Input, bytes], Any]) -> Series:
    """Header stamps and forces of WrenchStamped records, as ``convert_any`` reads them one by one.

    The records of one length whose CDR is little-endian, with the first one's frame_id and a valid
    header (``cdr.wrench``'s checks), are read in bulk by numpy; any other goes through ``convert_any``
    (a record it cannot read is skipped, as before). Same stamps, same bits of the doubles.
    """
    n = len(records)
    stamps = np.zeros(n, dtype=np.int64)
    vals = np.zeros((n, 3))
    ok = np.zeros(n, dtype=bool)
    by_len: dict[int, list[int]] = {}
    for i, rec in enumerate(records):
        by_len.setdefault(len(rec), []).append(i)
    slow: list[int] = []
    for size, idx in by_len.items():
        fast = _bulk_wrenches([records[i] for i in idx], size)
        if fast is None:
            slow += idx
            continue
        good, st, v = fast
        ii = np.asarray(idx)
        stamps[ii[good]], vals[ii[good]], ok[ii[good]] = st[good], v[good], True
        slow += ii[~good].tolist()
    for i in sorted(slow):
        try:
            c = convert_any(Input.WRENCH, records[i], fallback)
        except MessageError:
            continue
        stamps[i], vals[i], ok[i] = c[0], np.asarray(c[2], dtype=float), True
    return Series(stamps[ok], vals[ok])


def _bulk_wrenches(records: list[bytes], size: int) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """(readable in bulk, stamp ns, force) of same-size records; None when none of them can be."""
    if size < 16:
        return None
    buf = np.frombuffer(b"".join(records), dtype=np.uint8).reshape(len(records), size)
    head = records[0]
    (n_frame,) = struct.unpack_from("<I", head, 12)
    end = 16 + n_frame
    off = end + (-(end - 4) % 8)  # the doubles, aligned to 8 from the payload start (cdr._align)
    if n_frame < 1 or off + 48 > size:  # force and torque: cdr.wrench reads both
        return None
    try:
        bytes(head[16:end - 1]).decode()
    except UnicodeDecodeError:
        return None
    # same encapsulation (00 01: little-endian), same frame_id length, bytes and NUL as the first record
    good = (buf[:, :2] == np.frombuffer(b"\x00\x01", dtype=np.uint8)).all(axis=1)
    good &= (buf[:, 12:end] == buf[0, 12:end]).all(axis=1)
    good &= buf[0, end - 1] == 0
    sec = np.ascontiguousarray(buf[:, 4:8]).view("<i4")[:, 0].astype(np.int64)
    nsec = np.ascontiguousarray(buf[:, 8:12]).view("<u4")[:, 0].astype(np.int64)
    good &= nsec < 1_000_000_000
    force = np.ascontiguousarray(buf[:, off:off + 24]).view("<f8").astype(float)
    return good, sec * 1_000_000_000 + nsec, force

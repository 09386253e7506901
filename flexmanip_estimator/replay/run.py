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

import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from flexmanip_estimator.estimation.interface import ContactEstimator, Input, Reason, Rejection
from flexmanip_estimator.io.convert import MessageError
from flexmanip_estimator.io.feed import convert_any, dispatch
from flexmanip_estimator.replay.bag import REQUIRED_ROLES, BagReader, role_topics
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
               truth_topic: str | None = None, progress: bool = False, fit: bool = False) -> ReplayData:
    """Replay ``bag`` through the Estimator (``model``), the naive baseline (``naive``), the fit baseline (``fit``).

    ``baseline`` / ``fit``: whether to run the naive / the per-sample marker fit baseline.

    ``estimators`` overrides the set (name -> object with the on_* interface).
    ``until_s`` stops after that many seconds of log time from the bag start.
    Raises :class:`BagError` for bag problems, :class:`ReplayError` otherwise.
    """
    t_wall = time.monotonic()
    rig = RigParams.from_params(params)
    if estimators is None:
        estimators = {"model": make_estimator(rig, params)}
        if baseline:
            estimators = {**estimators, "naive": make_baseline(rig, params, **dict(baseline_kw or {}))}
        if fit:
            estimators = {**estimators, "fit": make_fit(rig, params)}
    tracks = {name: Track(name) for name in estimators}
    ests = list(estimators.items())
    topics = role_topics(params, measured_topic, truth_topic)
    from flexmanip_estimator.model.rotations import unit_quat_to_matrix  # closed form, cheaper than scipy per call

    with BagReader(bag, topics) as reader:
        info = reader.info(REQUIRED_ROLES)
        stop_ns = None if until_s is None else info.start_ns + round(until_s * 1e9)
        roles = tuple(r for r in ("pose", "twist", "markers", "input_wrench", "measured", "truth")
                      if r in info.topics)
        measured = Series() if "measured" in info.topics else None
        truth = Series() if "truth" in info.topics else None
        fin, tin = Series(), Series()
        total_s = info.duration_s if stop_ns is None else min(info.duration_s, until_s or 0.0)
        bar = Progress(total_s, progress)
        R = None
        inputs = 0
        first_ns: int | None = None
        tare_ns = round(tare_window_s * 1e9)
        raw_sum = np.zeros(6)
        raw_n = 0
        model_name = next(iter(estimators))
        n_msg = 0

        def fallback(inp: Input, data: bytes) -> Any:
            return reader.deserialize(data, _ROLE_OF[inp])

        for role, log_ns, data in reader.raw_messages(roles, stop_ns=stop_ns):
            n_msg += 1
            inp = _INPUT_OF[role]
            try:
                c = convert_any(inp, data, fallback)
            except MessageError as exc:  # reaches no estimator (as in the node): a bad_message of each
                if role == "input_wrench":
                    inputs += 1
                    for name, _ in ests:
                        tracks[name].add(Rejection(0, Reason.BAD_MESSAGE, str(exc), inp))
                continue
            if role == "input_wrench":
                st, force, torque = c[0], c[2], c[3]  # for the tare window and Fig. 5
                if first_ns is None:
                    first_ns = st
                    if tare_window_s > 0:
                        for _, est in ests:
                            est.tare(tare_window_s)
                if tare_window_s > 0 and st - first_ns < tare_ns:
                    raw_sum[:3] += force
                    raw_sum[3:] += torque
                    raw_n += 1
                inputs += 1
                for name, est in ests:
                    res = dispatch(est, Input.WRENCH, c)
                    if res is None:  # not for a wrench (the protocol)
                        continue
                    tracks[name].add(res)
                    if name == model_name and R is not None and not isinstance(res, Rejection):
                        tau = np.asarray(res.tau, dtype=float)
                        fin.stamps.append(st)
                        fin.values.append(R @ tau[:3])
                        tin.stamps.append(st)
                        tin.values.append(R @ tau[3:])
            elif role in ("pose", "twist", "markers"):
                for _, est in ests:
                    dispatch(est, inp, c)
                if role == "pose":
                    quat = np.asarray(c[3], dtype=float)
                    n = float(np.linalg.norm(quat))
                    if 0.5 < n < 1.5:  # a bad quaternion is the estimator's business; keep the last R
                        R = unit_quat_to_matrix(quat / n)
            else:
                ser = measured if role == "measured" else truth
                assert ser is not None
                ser.stamps.append(c[0])
                ser.values.append(np.asarray(c[2], dtype=float))
            if n_msg % 2000 == 0:
                bar.update((log_ns - info.start_ns) * 1e-9)
        bar.close()
    for name, est in ests:
        tracks[name].finish()
        tracks[name].bias = [float(b) for b in est.tare_bias]
        tracks[name].counters = {str(k): int(v) for k, v in est.counters.items()}
    return ReplayData(
        info=info, params_path=params_path, inputs=inputs, first_wrench_ns=first_ns,
        tare_window_s=max(0.0, tare_window_s), input_force=fin.finish(), input_torque=tin.finish(),
        input_raw_mean=(raw_sum / raw_n).tolist() if raw_n else None,
        measured=measured.finish() if measured is not None else None,
        truth=truth.finish() if truth is not None else None,
        tracks=tracks, wall_s=time.monotonic() - t_wall, stop_ns=stop_ns)

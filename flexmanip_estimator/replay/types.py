"""What the offline replay collects: one Track per estimator, stamped Series, ReplayData (no ROS, no bag)."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from flexmanip_estimator.estimation.interface import ForceEstimate, Rejection
from flexmanip_estimator.replay.bag import BagInfo


class ReplayError(Exception):
    """The replay cannot run (not a bag problem: e.g. the estimator refuses the params); one line."""


_NAN33 = np.full((3, 3), np.nan)


@dataclass
class Track:
    """What one estimator produced: the estimates (arrays after :meth:`finish`) and rejections."""

    name: str
    stamps: Any = field(default_factory=list)   # (n,) int64 ns
    lam: Any = field(default_factory=list)      # (n, 3) N, world
    q: Any = field(default_factory=list)        # (n,) m (NaN for the baseline)
    alpha: Any = field(default_factory=list)    # (n,) rad
    lam_cov: Any = field(default_factory=list)  # (n, 3, 3) N², world (NaN: the estimator gives none, the baseline)
    rejections: Counter = field(default_factory=Counter)
    bias: list[float] | None = None
    counters: dict[str, int] = field(default_factory=dict)  # the estimator's own: every input, by reason

    def add(self, result: ForceEstimate | Rejection) -> None:
        """Record an estimate or a rejection (counted by reason)."""
        if isinstance(result, Rejection):
            self.rejections[result.reason.value] += 1
            return
        self.stamps.append(int(result.stamp_ns))
        self.lam.append(np.asarray(result.lam, dtype=float))
        self.q.append(float(result.q))
        self.alpha.append(float(result.alpha))
        cov = getattr(result, "lam_cov", None)
        self.lam_cov.append(_NAN33 if cov is None else np.asarray(cov, dtype=float))

    def finish(self) -> Track:
        """Convert the lists to arrays (idempotent)."""
        self.stamps = np.asarray(self.stamps, dtype=np.int64).reshape(-1)
        self.lam = np.asarray(self.lam, dtype=float).reshape(-1, 3)
        self.q = np.asarray(self.q, dtype=float).reshape(-1)
        self.alpha = np.asarray(self.alpha, dtype=float).reshape(-1)
        self.lam_cov = np.asarray(self.lam_cov, dtype=float).reshape(-1, 3, 3)
        return self

    @property
    def has_sigma(self) -> bool:
        """Whether the estimator gave λ's covariance (the naive baseline does not)."""
        return bool(len(self.lam_cov)) and bool(np.isfinite(np.asarray(self.lam_cov)[:, 0, 0]).any())

    @property
    def sigma(self) -> np.ndarray:
        """(n, 3) 1σ of λ per world axis, N (NaN without a covariance)."""
        c = np.asarray(self.lam_cov, dtype=float).reshape(-1, 3, 3)
        return np.sqrt(np.clip(np.diagonal(c, axis1=1, axis2=2), 0.0, None))

    @property
    def count(self) -> int:
        """Number of estimates."""
        return len(self.stamps)


@dataclass
class Series:
    """A stamped 3-vector signal (header stamps, ns)."""

    stamps: Any = field(default_factory=list)
    values: Any = field(default_factory=list)

    def finish(self) -> Series:
        """Lists -> arrays."""
        self.stamps = np.asarray(self.stamps, dtype=np.int64).reshape(-1)
        self.values = np.asarray(self.values, dtype=float).reshape(-1, 3)
        return self


@dataclass
class ReplayData:
    """Everything the offline replay collected."""

    info: BagInfo
    params_path: str
    inputs: int
    first_wrench_ns: int | None
    tare_window_s: float
    input_force: Series        # tared input force at the body origin, world axes (Fig. 5)
    input_torque: Series       # tared input torque at the body origin, world axes (Fig. 5)
    input_raw_mean: list[float] | None  # mean raw input F/T over the tare window (sensor frame)
    measured: Series | None
    truth: Series | None
    tracks: dict[str, Track]
    wall_s: float
    stop_ns: int | None = None

    @property
    def scored_from_ns(self) -> int | None:
        """Estimates stamped before this are not scored (the tare window)."""
        if self.first_wrench_ns is None:
            return None
        return self.first_wrench_ns + round(self.tare_window_s * 1e9)

    @property
    def t0_ns(self) -> int:
        """Time origin of plots: the first input wrench (or the bag start)."""
        return self.first_wrench_ns if self.first_wrench_ns is not None else self.info.start_ns

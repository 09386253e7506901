"""Benchmark of the model's solve (a script, not a test): python bench/bench_model.py [n].

Prints median and p99 µs of one per-sample ContactModel.solve (building the matrices included),
of the batch path per sample, and of numpy's own 11 x 11 np.linalg.solve as the baseline, for each
mode shape with the paper's second-order axial shortening (eq. 5) and with the exact one (our
extension), plus the marker-fit kinematics (marker_positions + marker_jacobian) of both.
"""

from __future__ import annotations

import sys
import time

import numpy as np
from scipy.spatial.transform import Rotation

from flexmanip_estimator.model import ContactModel
from flexmanip_estimator.rig import RigParams


def _timeit(fn, n: int) -> np.ndarray:
    out = np.empty(n)
    for i in range(n):
        t0 = time.perf_counter_ns()
        fn(i)
        out[i] = time.perf_counter_ns() - t0
    return out / 1e3


def main() -> None:
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 20000
    rng = np.random.default_rng(0)
    rig = RigParams.default()
    R = Rotation.random(n, random_state=1).as_matrix()
    V, w = rng.normal(size=(n, 3)) * 0.2, rng.normal(size=(n, 3))
    ab, abd = rng.normal(size=(n, 2)) * 0.05, rng.normal(size=(n, 2)) * 0.2
    ab *= np.minimum(1.0, 0.1 / np.hypot(ab[:, 0], ab[:, 1]))[:, None]  # q <= 0.1 m (q/L <= 0.4)
    tau = rng.normal(size=(n, 6))
    K = rng.normal(size=(n, 11, 11)) + 11 * np.eye(11)
    rhs = rng.normal(size=(n, 11))
    rows = []
    base = _timeit(lambda i: np.linalg.solve(K[i], rhs[i]), n)
    rows.append(("np.linalg.solve 11x11 (baseline)", base))
    for axial in ("second_order", "exact"):
        for shape in ("clamped_free", "cubic", "tensioned"):
            cm = ContactModel(rig, mode_shape=shape, axial_shortening=axial)
            tag = f"{shape}, {axial}"
            cm.solve(R[0], V[0], w[0], ab[0], abd[0], tau[0])
            rows.append((f"solve, {tag}", _timeit(
                lambda i, cm=cm: cm.solve(R[i], V[i], w[i], ab[i], abd[i], tau[i]), n)))
            if shape == "tensioned":
                rows.append((f"solve, {tag}, tension given", _timeit(
                    lambda i, cm=cm: cm.solve(R[i], V[i], w[i], ab[i], abd[i], tau[i], tension=13.0), n)))
            chunk = 1000
            per = []
            for k in range(0, n - chunk + 1, chunk):
                sl = slice(k, k + chunk)
                t0 = time.perf_counter_ns()
                cm.solve_batch(R[sl], V[sl], w[sl], ab[sl], abd[sl], tau[sl])
                per.append((time.perf_counter_ns() - t0) / 1e3 / chunk)
            rows.append((f"solve_batch ({chunk}/call) per sample, {tag}", np.array(per)))
            if shape == "clamped_free":
                lk, co = cm.link, cm.link.coeffs()
                rows.append((f"marker_positions + marker_jacobian, {axial}", _timeit(
                    lambda i, lk=lk, co=co: (lk.marker_positions(co, ab[i]), lk.marker_jacobian(co, ab[i])), n)))
    med0 = float(np.median(base))
    print(f"{'path':64s} {'median µs':>10s} {'p99 µs':>10s} {'/ baseline':>10s}")
    for name, t in rows:
        med = float(np.median(t))
        print(f"{name:64s} {med:10.2f} {float(np.percentile(t, 99)):10.2f} {med / med0:10.2f}")


if __name__ == "__main__":
    main()

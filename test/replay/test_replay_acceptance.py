"""Acceptance on the bundled bags (bags/<name>/ + bags/<name>.params.yaml).

Offline, each whole bag: errors against the measured contact force, RMSE <= 0.15 N on
each axis, p99 |e_z| <= 0.5 N, and RMSE at most half of the naive baseline's on every
axis. Through the live node, the first THROUGH_NODE_S seconds at the bag's original
rate: the same estimates as the offline replay (same samples, force within 1e-6 N)
and none missing. The bars are the issue's; they are not to be loosened.
"""

from pathlib import Path

import pytest
import yaml

from flexmanip_estimator.params import NODE_NAME, load_params_file, params_section
from flexmanip_estimator.replay import core

BAGS_DIR = Path(__file__).resolve().parents[2] / "bags"
BAGS = sorted(p for p in BAGS_DIR.iterdir() if (p / "metadata.yaml").is_file()) if BAGS_DIR.is_dir() else []
TARE_S = 0.5
THROUGH_NODE_S = 3.0  # > tare window; keeps the through-node tests to a few seconds each
# Measured 2026-12-18 (tare window 0.5 s), per bag: per-axis RMSE (N), RMSE / the naive baseline's, p99 |e_z| (N).
# The reference is the bag's measured contact wrench (its own ~20 mN of sensor noise is in every RMSE), so the
# bounds are 2x these (issue 23), not issue 12's targets, which are for the true force.
MEASURED = {
    "gentle": {"rmse": (0.0208, 0.0208, 0.0219), "naive_ratio": (0.058, 0.064, 0.045), "p99_z": 0.0564},
    "occluded_noisy": {"rmse": (0.0617, 0.0622, 0.0624), "naive_ratio": (0.096, 0.104, 0.106), "p99_z": 0.1608},
    "vigorous": {"rmse": (0.0207, 0.0209, 0.0217), "naive_ratio": (0.047, 0.033, 0.048), "p99_z": 0.0566},
}
# s, above the bags' transport delays (mocap 3-8 ms; the twist, stamped mid-window, up to 33 ms at 120 Hz) and
# above what a loaded machine adds: beside a busy process and a second test run (load ~4 on 2 cores) the node's
# wrench latency reached p99 188 ms, and with a 40 ms lag 887 of 2937 estimates used other samples than offline.
# max_input_age likewise, or a pose that arrives 50 ms after its wrench makes a stale_pose offline never sees.
ALIGNMENT_LAGS = {"mocap_lag": 0.25}
ALIGNMENT_AGE = {"max_input_age": 0.5}
# These tests compare the node's processing with the offline replay, message for message, so the transport
# must not lose any: with the default best-effort sensor QoS a CI machine beside a busy process lost 59 of
# 2947 wrenches in DDS (the node's own count), and every lost mocap sample changes later estimates. Reliable
# inputs, deep enough for 10 s at 1 kHz; the player copies the QoS from the node's subscriptions. The
# best-effort default is exercised by the live tests of test/ros/.
LOSSLESS_QOS = {"inputs": "reliable", "depth": 10000, "estimate_depth": 10000}


def lossless_params_file(bag: Path, directory: Path, estimator: dict | None = None,
                         top: dict | None = None) -> Path:
    """The bag's params file with LOSSLESS_QOS (and ``estimator`` / top-level overrides), written to ``directory``."""
    doc = yaml.safe_load(params_of(bag).read_text(encoding="utf-8"))
    section = params_section(doc)
    section.setdefault("qos", {}).update(LOSSLESS_QOS)
    section.setdefault("estimator", {}).update(estimator or {})
    section.update(top or {})
    pfile = directory / f"{bag.name}.lossless.yaml"
    pfile.write_text(yaml.safe_dump(doc), encoding="utf-8")
    return pfile
LIVE_VS_OFFLINE_MAX = 0.05  # N, with the default (measured) lag: issue 12's target

pytestmark = pytest.mark.skipif(not BAGS, reason="no bundled bags in bags/ yet (sim/ writes them)")


def params_of(bag: Path) -> Path:
    p = bag.parent / f"{bag.name}.params.yaml"
    assert p.is_file(), f"{bag} has no {p.name} beside it"
    return p


@pytest.fixture(scope="module", params=BAGS, ids=[b.name for b in BAGS])
def offline(request):
    bag = request.param
    params = load_params_file(params_of(bag))
    data = core.run_replay(bag, params, tare_window_s=TARE_S)
    return bag, data, core.build_report(data)


def test_offline_accuracy(offline):
    bag, _, rep = offline
    print("\n" + core.format_table(rep))
    err = rep["error"]
    assert err is not None, f"{bag.name} has no measured contact wrench"
    naive = rep["baselines"]["naive"]["error"]
    m = MEASURED[bag.name]
    fails = []
    for i, ax in enumerate(("x", "y", "z")):
        rmse_max, ratio_max = 2 * m["rmse"][i], 2 * m["naive_ratio"][i]
        if not err[ax]["rmse"] <= rmse_max:
            fails.append(f"RMSE {ax} {err[ax]['rmse']:.4f} > {rmse_max:.4f}")
        if not err[ax]["rmse"] <= ratio_max * naive[ax]["rmse"]:
            fails.append(f"RMSE {ax} {err[ax]['rmse']:.4f} > {ratio_max:.3f} x naive {naive[ax]['rmse']:.4f}")
    if not err["z"]["p99_abs"] <= 2 * m["p99_z"]:
        fails.append(f"p99 |e_z| {err['z']['p99_abs']:.4f} > {2 * m['p99_z']:.4f}")
    assert not fails, f"{bag.name}: " + "; ".join(fails)


def test_offline_coverage(offline):
    """Errors over a few easy samples would mean little: every input wrench but the start-up's gives an estimate
    (measured 2026-12-18: 99.75-99.86 %; issue 12's target 99 %)."""
    bag, _, rep = offline
    assert rep["estimates"] >= 0.99 * rep["inputs"], f"{bag.name}: {rep['estimates']} of {rep['inputs']}, " + str(
        rep["rejections"])


@pytest.fixture(scope="module", params=BAGS, ids=[b.name for b in BAGS])
def through_node(request, tmp_path_factory):
    from flexmanip_estimator.replay.through_node import run_through_node

    bag = request.param
    # Live, topics interleave differently from the recording (mocap is 3-8 ms late, the tracker's
    # twist another half window); a fixed mocap lag above those delays makes every estimate use the same
    # samples whatever the arrival order, so node and replay must agree to the last bit.
    pfile = lossless_params_file(bag, tmp_path_factory.mktemp("params"), ALIGNMENT_LAGS, ALIGNMENT_AGE)
    params = load_params_file(pfile)
    data = core.run_replay(bag, params, tare_window_s=TARE_S, until_s=THROUGH_NODE_S, baseline=False)
    rep = run_through_node(bag, pfile, params, data, rate=1.0, tare_window_s=TARE_S, until_s=THROUGH_NODE_S,
                           timeout_s=30.0)
    return bag, data, rep


def test_through_node_no_estimate_missing(through_node):
    from flexmanip_estimator.replay.through_node import format_through_node

    bag, _, rep = through_node
    print("\n" + format_through_node(rep))
    assert rep["offline_estimates"] > 0
    assert rep["missing"] == 0, (f"{bag.name}: {rep['missing']} of {rep['offline_estimates']} estimates missing "
                                 f"through the node (latency {rep['latency_s']}, "
                                 f"node diagnostics {rep.get('node_diagnostics')}, node log {rep['node_log']})")
    assert rep["extra"] == 0 and rep["duplicates"] == 0


def test_through_node_same_estimates_as_offline(through_node):
    bag, _, rep = through_node
    assert rep["common"] > 0
    assert rep["n_diff_over_1e-6"] == 0, (
        f"{bag.name}: {rep['n_diff_over_1e-6']} of {rep['common']} common estimates differ by > 1e-6 N "
        f"(max {rep['max_abs_diff_vs_offline']:.3g} N)")


def test_through_node_accuracy(through_node):
    """The node's estimates (fixed lag ALIGNMENT_LAGS) against the measured force, within the offline bars.

    Node == offline bit for bit, so an offline defect reaches the topic unseen by the tests above: at a fixed
    lag of 0.25 s the estimates diverged to |λ| ~1e217 N (RMSE inf here) until the kept accelerations were
    re-solved on long chains (kernel/fusion.py: integrate_chain). Measured 2026-12-18 (first THROUGH_NODE_S s,
    x/y/z): gentle 34/36/22 mN, occluded_noisy 100/94/61 mN, vigorous 31/28/21 mN; bars 2x MEASURED.
    """
    bag, _, rep = through_node
    err = rep.get("error")
    assert err is not None, f"{bag.name}: no measured contact wrench matched"
    m = MEASURED[bag.name]
    fails = [f"RMSE {ax} {err[ax]['rmse']:.4f} > {2 * m['rmse'][i]:.4f}" for i, ax in enumerate(("x", "y", "z"))
             if not err[ax]["rmse"] <= 2 * m["rmse"][i]]
    assert not fails, f"{bag.name} through the node: " + "; ".join(fails)


def test_through_node_waits_for_a_publisher_on_each_input() -> None:
    """The through-node player plays only once the node's /diagnostics list a publisher on all four inputs."""
    from types import SimpleNamespace as NS

    from flexmanip_estimator.replay.through_node import _inputs_known

    def arr(*counts: str, key: str = "publishers") -> NS:
        names = ("body pose", "body twist", "arm markers", "input wrench")
        status = [NS(name=f"{NODE_NAME}: {n}", values=[NS(key="topic", value="/t"), NS(key=key, value=c)])
                  for n, c in zip(names, counts, strict=False)]
        status.append(NS(name=f"{NODE_NAME}: estimator", values=[NS(key="estimates_published", value="0")]))
        status.append(NS(name="other_node: x", values=[NS(key="publishers", value="0")]))
        return NS(status=status)

    assert _inputs_known(arr("1", "1", "1", "2")) is True
    assert _inputs_known(arr("1", "0", "1", "1")) is False  # the twist's writer not matched yet
    assert _inputs_known(arr("1", "1", "1")) is False  # an input missing from the array
    assert _inputs_known(arr("1", "1", "1", "1", key="other")) is None  # an older node: no such key


@pytest.mark.skipif(not (BAGS_DIR / "gentle").is_dir(), reason="bundled bag gentle missing")
def test_through_node_default_lag_close_to_offline(tmp_path):
    """The estimator's defaults (mocap lag measured online, 5 ms steps): live estimates within 50 mN of offline.
    The transport is made lossless (LOSSLESS_QOS) for the same reason as above."""
    from flexmanip_estimator.replay.through_node import run_through_node

    bag = BAGS_DIR / "gentle"
    pfile = lossless_params_file(bag, tmp_path)
    params = load_params_file(pfile)
    data = core.run_replay(bag, params, tare_window_s=TARE_S, until_s=THROUGH_NODE_S, baseline=False)
    rep = run_through_node(bag, pfile, params, data, rate=1.0, tare_window_s=TARE_S,
                           until_s=THROUGH_NODE_S, timeout_s=30.0)
    print(f"\nlive vs offline, default lag: max |difference| {rep['max_abs_diff_vs_offline'] * 1e3:.2f} mN over "
          f"{rep['common']} common estimates, {rep['missing']} missing")
    assert rep["common"] >= 0.99 * rep["offline_estimates"]
    assert rep["max_abs_diff_vs_offline"] <= LIVE_VS_OFFLINE_MAX

"""The node's /diagnostics as a pure function (ros/diagnostics.py): counters in, DiagnosticArray out, no node."""

from __future__ import annotations

import dataclasses

import pytest

pytest.importorskip("diagnostic_msgs")

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticStatus

from flexmanip_estimator.estimation.interface import Health, Input, InputHealth
from flexmanip_estimator.params import defaults
from flexmanip_estimator.ros import diagnostics as diag

SETTINGS = dataclasses.replace(diag.Settings.from_values(defaults()), optional=frozenset())  # every input required
FILTER = diag.Settings.from_values(defaults())  # the default state filter: twist and markers optional


def _by_name(arr) -> dict[str, tuple[int, str, dict[str, str]]]:
    return {s.name.split(": ", 1)[1]: (s.level, s.message, {kv.key: kv.value for kv in s.values}) for s in arr.status}


def test_nothing_received_is_an_error_per_input() -> None:
    arr, mark = diag.build(10.0, Time(sec=3), diag.NodeCounters(), diag.Mark(9.0), health=None, counters={},
                            s=SETTINGS)
    st = _by_name(arr)
    assert arr.header.stamp.sec == 3
    for human in ("body pose", "body twist", "arm markers", "input wrench"):
        level, msg, values = st[human]
        assert level == DiagnosticStatus.ERROR and msg.startswith("no message received") and "(no publisher)" in msg
        assert values["age_s"] == "never"
    assert st["estimator"][:2] == (DiagnosticStatus.ERROR, "no input wrench: no estimates")
    assert mark.t == 10.0 and mark.published == 0


def test_state_filter_inputs_twist_and_markers_are_optional() -> None:
    """The state filter runs from pose + P_C: no twist or markers is OK, a stalled one a WARN, not an ERROR."""
    arr, _ = diag.build(10.0, Time(), diag.NodeCounters(), diag.Mark(9.0), health=None, counters={}, s=FILTER)
    st = _by_name(arr)
    for human in ("body pose", "input wrench"):
        assert st[human][0] == DiagnosticStatus.ERROR
    for human in ("body twist", "arm markers"):
        level, msg, _ = st[human]
        assert level == DiagnosticStatus.OK and "optional" in msg
    c = diag.NodeCounters()
    for st_in in c.inputs.values():
        st_in.received, st_in.last_rx, st_in.publishers = 100, 9.0, 1
    arr, _ = diag.build(10.0, Time(), c, diag.Mark(9.0), health=None, counters={}, s=FILTER)
    st = _by_name(arr)
    assert st["arm markers"][0] == DiagnosticStatus.WARN and st["arm markers"][1].startswith("stale")
    assert st["body pose"][0] == DiagnosticStatus.ERROR


def test_rates_and_drops_are_per_period() -> None:
    c = diag.NodeCounters()
    for key, st in c.inputs.items():
        st.received, st.last_rx, st.publishers = 100, 9.99, 1
        if key is Input.POSE:
            st.rejected = {"non_finite": 60}
    c.published = 90
    c.wrench_rejected = {"stale_pose": 10}
    c.inputs[Input.MARKERS].stale_wrenches = 10
    arr, mark = diag.build(10.0, Time(), c, diag.Mark(9.0), health=Health(tare_state="running"),
                           counters={"estimates": 90}, s=SETTINGS)
    st = _by_name(arr)
    level, msg, values = st["body pose"]
    assert level == DiagnosticStatus.WARN and msg == "60 of 100 messages rejected"
    assert values["rejected.non_finite"] == "60" and values["rate_hz"] == "100.0"
    assert st["body twist"][:2] == (DiagnosticStatus.OK, "100 Hz")
    level, msg, values = st["arm markers"]  # 10 of 100 input wrenches dropped for it
    assert level == DiagnosticStatus.ERROR and msg.startswith("too old at the F/T stamps")
    assert values["input_wrenches_dropped_for_it"] == "10"
    level, msg, values = st["estimator"]
    assert level == DiagnosticStatus.WARN
    assert msg == "10 of 100 input wrenches rejected (stale_pose 10); tare running"
    assert values["dropped.stale_pose"] == "10" and values["counter.estimates"] == "90"
    # a second array one second later with no new traffic: the period counts restart from the mark
    arr, _ = diag.build(11.0, Time(), c, mark, health=Health(), counters={}, s=SETTINGS)
    st = _by_name(arr)
    assert st["body twist"][0] == DiagnosticStatus.ERROR and st["body twist"][1].startswith("stale")
    assert st["estimator"][:2] == (DiagnosticStatus.ERROR, "no input wrench: no estimates")


def test_health_entries_go_to_their_input() -> None:
    h = Health(inputs={Input.MARKERS: InputHealth(5, 0.001, 240.0)}, marker_residual=[1e-4], markers_used=[True],
               tare_state="done", tare_bias=[0.5, 0, 0, 0, 0, 0])
    arr, _ = diag.build(1.0, Time(), diag.NodeCounters(), diag.Mark(0.0), health=h, counters={}, s=SETTINGS)
    st = _by_name(arr)
    markers = list(st["arm markers"][2])
    assert markers[-5:] == ["marker_residual", "markers.age_s", "markers.last_stamp_ns", "markers.rate_hz",
                            "markers_used"]
    assert st["arm markers"][2]["markers.rate_hz"] == "240"
    assert "markers.rate_hz" not in st["body pose"][2]
    est = st["estimator"][2]
    assert est["tare.state"] == "done" and est["tare.bias"] == "[0.5, 0, 0, 0, 0, 0]"


def test_unknown_values_are_absent_and_numbers_parse() -> None:
    """A value not known yet (no marker used in the period, no estimate, no reset) is left out, never "" (issue 20):
    a monitor that parses ``marker_residual`` or ``constraint_error`` as numbers gets numbers or nothing."""
    c = diag.NodeCounters()
    for st_in in c.inputs.values():
        st_in.received, st_in.last_rx, st_in.publishers = 100, 9.99, 1
    h = Health(newest_stamp_ns=9_990_000_000, inputs={i: InputHealth(9_990_000_000, 0.0, 240.0) for i in Input},
               marker_residual=None, markers_used=None, constraint_error=None, filter={"process_noise_scale": 0.5})
    arr, _ = diag.build(10.0, Time(sec=10), c, diag.Mark(9.0), health=h, counters={}, s=FILTER)
    for s in arr.status:
        for kv in s.values:
            assert kv.value != "", (s.name, kv.key)
    st = _by_name(arr)
    assert "marker_residual" not in st["arm markers"][2]
    assert "constraint_error" not in st["estimator"][2]
    assert float(st["estimator"][2]["filter.process_noise_scale"]) == 0.5


def test_current_sigma_and_a_stale_covariance() -> None:
    """The estimator's status reports the last estimate's σ per world axis (lambda_sigma_N; n/a for the naive
    baseline, which has no covariance) and WARNs when that estimate's covariance was not its own (not finite)."""
    import numpy as np

    from flexmanip_estimator.estimation.interface import Estimate

    def est(**kw) -> Estimate:
        z3 = np.zeros(3)
        return Estimate(1, z3, 0.0, 0.0, False, 1.0, np.zeros(0), np.zeros(2), np.zeros(2), np.zeros(6), **kw)

    c = diag.NodeCounters()
    for st_in in c.inputs.values():
        st_in.received, st_in.last_rx, st_in.publishers = 100, 9.99, 1
    c.published = 10
    c.last_estimate = est(lam_cov=np.diag([4e-4, 9e-4, 2.5e-3]))
    arr, _ = diag.build(10.0, Time(), c, diag.Mark(9.0), health=None, counters={}, s=FILTER)
    level, _, values = _by_name(arr)["estimator"]
    assert values["lambda_sigma_N"] == "[0.02, 0.03, 0.05]" and level == DiagnosticStatus.OK
    c.last_estimate = est(lam_cov=np.diag([4e-4, 9e-4, 2.5e-3]), lam_cov_fresh=False)
    arr, _ = diag.build(10.0, Time(), c, diag.Mark(9.0), health=None, counters={}, s=FILTER)
    level, msg, _ = _by_name(arr)["estimator"]
    assert level == DiagnosticStatus.WARN and "covariance was not finite" in msg
    c.last_estimate = est()  # lam_cov None: a baseline
    arr, _ = diag.build(10.0, Time(), c, diag.Mark(9.0), health=None, counters={}, s=FILTER)
    assert _by_name(arr)["estimator"][2]["lambda_sigma_N"] == "n/a"

"""REFERENCE OUTPUTS: the three bundled bags must give, message for message, what the reference recorded.

``test/data/reference/<bag>.npz`` holds every input message's outcome (estimate / rejection reason /
none) and every estimate's λ, (a, b), (ȧ, ḃ), cond, and the final counters, recorded from the reference
estimator (see its README.md for the commit). The check: the same messages, the same outcomes, λ within
1e-9 N per axis, (a, b) within 1e-9 m, the same counters (:mod:`flexmanip_estimator.validation.reference`).

A change that moves λ (or flips an outcome) must regenerate the reference IN THE SAME COMMIT, with the
measured reason in the commit message::

    PYTHONPATH=. python -m flexmanip_estimator.validation.reference record --out test/data/reference bundled dev

(``make reference-record``; ``make reference-check`` also checks the 12 dev recordings of the family). A named
last-bit outcome flip can be excused instead with ``check --allowed FILE`` / ``compare(..., allowed=...)``.

The second half tests ``compare`` itself, so that this check can fail.
"""

from pathlib import Path

import numpy as np
import pytest

from flexmanip_estimator.validation import reference

REF_DIR = Path(__file__).resolve().parents[1] / "data" / "reference"
pytestmark = pytest.mark.reference


@pytest.mark.parametrize("name", reference.BUNDLED)
def test_bundled_bag_matches_the_reference(name):
    (rec,) = reference.recordings(["bundled"], only=[name])
    rep = reference.compare(reference.load(REF_DIR / f"{name}.npz"), reference.record_one(rec))
    assert rep.ok, f"\n{rep}\nIf λ moved on purpose, regenerate the reference in this commit (module docstring)."
    assert rep.estimates > 0


# ---------------------------------------------------------------------------------------------- compare
@pytest.fixture(scope="module")
def ref():
    return reference.load(REF_DIR / "occluded_noisy.npz")


def _copy(rec):
    return {k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in rec.items()}


def _msg_of_estimate(rec, row):
    """Index in the message sequence of estimate row ``row``."""
    est = rec["outcome_names"][rec["outcome"]] == reference.ESTIMATE
    return int(np.flatnonzero(est)[row])


def test_compare_identical_is_ok(ref):
    rep = reference.compare(ref, _copy(ref))
    assert rep.ok and rep.max_dlam == [0.0, 0.0, 0.0] and rep.estimates == len(ref["lam"])
    assert "OK" in rep.summary()


def test_compare_lambda_beyond_tolerance_fails_within_passes(ref):
    new = _copy(ref)
    row = len(new["lam"]) // 2
    new["lam"][row, 1] += 2e-9
    rep = reference.compare(ref, new)
    assert not rep.ok and rep.lam_exceed == 1 and rep.outcome_mismatches == 0
    assert rep.max_dlam[1] == pytest.approx(2e-9, rel=1e-3) and rep.max_dlam[0] == 0.0
    assert rep.diffs[0].index == _msg_of_estimate(ref, row) and rep.diffs[0].role == "wrench"
    text = str(rep)
    assert "FAIL" in text and f"#{rep.diffs[0].index} wrench" in text and "|Δλ| 2.0" in text
    new = _copy(ref)
    new["lam"][row, 1] += 5e-10
    rep = reference.compare(ref, new)
    assert rep.ok and rep.max_dlam[1] == pytest.approx(5e-10, rel=1e-3)
    new["ab"][row, 0] += 2e-9  # (a, b) has its own 1e-9 m
    assert not reference.compare(ref, new).ok


def test_compare_outcome_change_fails_unless_allowed(ref):
    new = _copy(ref)
    names = new["outcome_names"].tolist()
    i = _msg_of_estimate(ref, 10)
    # the estimate becomes a rejection: the outcome table of the new run may differ from the reference's
    new["outcome_names"] = np.array([*names, "gate_flip_test"])
    new["outcome"][i] = len(names)
    keep = np.ones(len(new["lam"]), bool)
    keep[10] = False
    for k in ("est_stamp", "lam", "ab", "ab_dot", "cond"):
        new[k] = new[k][keep]
    rep = reference.compare(ref, new)
    assert not rep.ok and rep.outcome_mismatches == 1 and rep.lam_exceed == 0
    d = rep.diffs[0]
    assert (d.index, d.ref, d.new) == (i, "estimate", "gate_flip_test")
    name, stamp = str(ref["name"]), int(ref["stamp"][i])
    ok = reference.compare(ref, new, allowed={(name, stamp, "wrench"): "χ² gate at the last bit"})
    assert ok.ok and ok.allowed_flips == 1 and ok.outcome_mismatches == 0 and "allowed: χ² gate" in str(ok)
    # a flip named for another recording, stamp or role is not excused
    for key in ((name + "x", stamp, "wrench"), (name, stamp + 1, "wrench"), (name, stamp, "pose")):
        assert not reference.compare(ref, new, allowed={key: "not this one"}).ok
    assert reference.compare(ref, new, allowed=[(name, stamp, "wrench", "as 4-tuples")]).ok


def test_compare_messages_and_counters(ref):
    new = _copy(ref)
    new["stamp"][5] += 1
    rep = reference.compare(ref, new)
    assert not rep.ok and rep.sequence_mismatch == 5
    short = {**_copy(ref), "role": ref["role"][:-1], "stamp": ref["stamp"][:-1], "outcome": ref["outcome"][:-1]}
    assert not reference.compare(ref, short).ok
    new = _copy(ref)
    new["counter_values"][0] += 1
    rep = reference.compare(ref, new)
    assert not rep.ok and len(rep.counters) == 1 and "counter" in str(rep)


def test_save_load_round_trip(ref, tmp_path):
    path = tmp_path / "x.npz"
    reference.save(path, ref, {"commit": "abc", "command": "test"})
    back = reference.load(path)
    assert back["meta"] == {"commit": "abc", "command": "test"}
    assert reference.compare(ref, back).ok and np.array_equal(back["lam"], ref["lam"])
    assert back["lam"].dtype == np.float64


def test_reference_readme_names_no_machine_path(tmp_path) -> None:
    """A recording under the repository is named relative to it; one in a cache outside (a symlinked family
    cache) by its folder and key only."""
    from flexmanip_estimator.validation import reference

    inside = reference.REPO / "out" / "family" / "f00-abc"
    assert reference._rel(inside) == "out/family/f00-abc"
    outside = tmp_path / "family" / "f02-def"
    assert reference._rel(outside) == "family/f02-def"

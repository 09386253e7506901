"""The σ budget (validation/sigma_terms.py): its terms add up to the published covariance (eq. Σλ of docs/model.md)."""

from __future__ import annotations

import numpy as np

from flexmanip_estimator.validation import calibration as cal
from flexmanip_estimator.validation import sigma_terms as st


def test_the_terms_add_up_to_the_published_sigma():
    """s_cm (state_p + state_q) + wrench is λ's published variance per world axis, on a bundled bag; the lateral σ
    is the state's (the F/T reaches λ_x, λ_y weakly), and the δθ and δ(a, b) blocks alone exceed the state part (the
    pinned tip correlates them: their cross term cancels most of it)."""
    r = next(x for x in cal.recordings(["bundled"], "out/family") if x.name == "gentle")
    rec = st.record(r, until_s=6.0)
    T, scm, sig = rec["terms"], rec["scm"], rec["sigma"]
    assert T.shape == (sig.shape[0], len(st.TERMS), 3) and sig.shape[0] > 1000
    total = scm[:, None] * (T[:, 0] + T[:, 1]) + T[:, 2]
    np.testing.assert_allclose(np.sqrt(total), sig, rtol=1e-9, atol=1e-12)
    state = scm[:, None] * (T[:, 0] + T[:, 1])
    assert np.median(state[:, :2] / (state[:, :2] + T[:, 2, :2])) > 0.9
    assert np.all(np.median(T[:, 4, :2] + T[:, 5, :2], axis=0) > np.median(T[:, 0, :2], axis=0))
    assert 0.0 < np.min(scm) <= np.max(scm) <= 1.0
    assert "e² ≈" in st.table(rec)

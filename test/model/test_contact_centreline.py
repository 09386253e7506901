"""Pure-numpy outputs around the estimate: the contact state (contact.py) and the link centreline (centreline.py)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from flexmanip_estimator.centreline import Centreline, distance_to_polyline
from flexmanip_estimator.contact import contact_state, unit_normal
from flexmanip_estimator.model.link import LinkModel
from flexmanip_estimator.params import ParamError
from flexmanip_estimator.rig import RigParams

Z = (0.0, 0.0, 1.0)


def test_pressing_contact_inside_the_cone() -> None:
    fn, ft, margin = contact_state((0.3, -0.4, -10.0), Z, 0.5)
    assert fn == pytest.approx(10.0) and ft == pytest.approx(0.5)
    assert margin == pytest.approx(0.5 * 10.0 - 0.5)


def test_tilted_normal_decomposes_lambda() -> None:
    n = unit_normal((1.0, 0.0, 1.0))
    lam = np.array([-3.0, 2.0, -1.0])
    fn, ft, margin = contact_state(lam, n, 0.8)
    nv = np.array(n)
    assert fn == pytest.approx(-lam @ nv)
    assert ft == pytest.approx(np.linalg.norm(lam - (lam @ nv) * nv))
    assert fn**2 + ft**2 == pytest.approx(lam @ lam)  # normal and tangential parts are orthogonal
    assert margin == pytest.approx(0.8 * fn - ft)


def test_zero_friction_coefficient_gives_zero_margin() -> None:
    assert contact_state((1.0, 2.0, -5.0), Z, 0.0)[2] == 0.0


def test_hanging_rig_pulls_its_attachment() -> None:
    """At rest under the stand λ_z = −m g; the stand's underside faces down (n = −z): F_n < 0, pulling."""
    fn, ft, margin = contact_state((0.0, 0.0, -13.66), (0.0, 0.0, -1.0), 0.5)
    assert fn == pytest.approx(-13.66) and ft == 0.0 and margin == pytest.approx(-0.5 * 13.66)
    # the default normal (+z, a floor) reads the same λ as pressing down onto it
    assert contact_state((0.0, 0.0, -13.66), Z, 0.0) == (pytest.approx(13.66), 0.0, 0.0)


def test_normal_is_normalised_and_must_not_be_zero() -> None:
    assert unit_normal((0.0, 0.0, 2.0)) == (0.0, 0.0, 1.0)
    with pytest.raises(ParamError, match=r"contact\.normal"):
        unit_normal((0.0, 0.0, 0.0))


RIGS = {
    "paper": RigParams.default(),
    "shipped": dataclasses.replace(RigParams.default(), link_mode_shape="tensioned", link_axial_shortening="exact"),
    "cubic": dataclasses.replace(RigParams.default(), link_mode_shape="cubic"),
}


@pytest.fixture(params=sorted(RIGS), ids=sorted(RIGS))
def rig(request) -> RigParams:
    return RIGS[request.param]


def test_straight_link_is_the_z_axis(rig: RigParams) -> None:
    line = Centreline(rig).body((0.0, 0.0))
    root_z = 0.5 * rig.body_size[2]
    assert np.allclose(line[:, :2], 0.0)
    assert line[0, 2] == pytest.approx(root_z) and line[-1, 2] == pytest.approx(root_z + rig.link_length)
    assert np.all(np.diff(line[:, 2]) > 0)


@pytest.mark.parametrize("ab", [(0.02, 0.0), (0.03, -0.05), (-0.06, 0.04)])
def test_line_passes_the_models_markers_and_ends_at_its_tip(rig: RigParams, ab: tuple[float, float]) -> None:
    link = LinkModel(rig)
    co = link.coeffs(link.hanging_tension)
    cl = Centreline(rig, link=link)
    line = cl.body(ab)
    assert np.array_equal(line[-1], link.tip_position(co, ab))
    # the model's marker points lie on the polyline (to the sampling's chord error)
    for m in link.marker_positions(co, ab):
        assert distance_to_polyline(m, line) < 2e-4, m
    # inextensible: the polyline is as long as the link (chords slightly shorter)
    length = np.linalg.norm(np.diff(line, axis=0), axis=1).sum()
    assert length == pytest.approx(rig.link_length, rel=2e-3)


def test_fine_profile_matches_marker_positions_at_their_arclengths(rig: RigParams) -> None:
    """The quadrature of u(s) agrees with the model's at the marker arclengths (same φ, same shortening)."""
    s = np.array([0.063, 0.126, 0.189, 0.252])
    link = LinkModel(dataclasses.replace(rig, marker_arclengths=s))
    ab = (0.04, 0.03)
    want = link.marker_positions(link.coeffs(link.hanging_tension), ab)
    cl = Centreline(rig, points=2000, link=link)  # every node of the fine grid
    line = cl.body(ab)
    got = np.stack([np.interp(s, cl.arclengths, line[:, k]) for k in range(3)], axis=1)
    assert np.abs(got - want).max() < 5e-6  # linear interpolation of the 0.6 mm grid: ~1 µm


def test_world_applies_the_body_pose(rig: RigParams) -> None:
    cl = Centreline(rig)
    R = Rotation.from_euler("xyz", [0.3, -0.2, 1.0]).as_matrix()
    p = np.array([0.5, -1.0, 2.0])
    assert np.allclose(cl.world((0.02, 0.01), R, p), cl.body((0.02, 0.01)) @ R.T + p)
    assert math.isfinite(cl.world((0.0, 0.0), np.eye(3), p).sum())

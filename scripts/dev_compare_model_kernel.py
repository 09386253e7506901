"""Dev check (run once, then deleted): the numba model kernels against the Python reference they port.

Every kernel of flexmanip_estimator.estimation.kernel.model against LinkModel / ContactModel /
ConstrainedStateFilter on >= 2000 random states per configuration (3 mode shapes x 2 axial
shortenings), incl. states near and beyond the reach limit, q -> 0, tension None and given,
non-finite and overflowing inputs. Prints the max abs/rel differences and any decision mismatch.
"""

from __future__ import annotations

import math
import sys

import numpy as np

sys.path.insert(0, "test")
from test_model_dynamics import RIG2, _state

from flexmanip_estimator.estimation.kernel import model as km
from flexmanip_estimator.estimation.kernel.model_data import model_arrays
from flexmanip_estimator.estimation.state_filter import ConstrainedStateFilter
from flexmanip_estimator.model import ContactModel, ModelError

N_STATES = 2500


def status_of(exc: ModelError) -> int:
    """The kernel's status code of a ModelError of the reference."""
    s = str(exc)
    if "stretch" in s:
        return 1
    if "non-finite input" in s or "tension must be finite" in s:
        return 2
    if "solve failed" in s or "non-finite result" in s:
        return 3
    raise AssertionError(s)


def states(rng, cm):
    """Random states (R, V, ω, ab, ȧḃ, τ, tension or None) of every kind the check covers."""
    link = cm.link
    L = link.length
    reach = 0.9 * L
    if link.axial_exact:
        dm = link.coeffs(link.hanging_tension).dphi2_max if link.tension_dependent else link.coeffs().dphi2_max
        reach = min(reach, 1.0 / math.sqrt(dm))
    for k in range(N_STATES):
        R, V, w, ab, abd, tau = _state(rng)
        kind = k % 10
        if kind == 1:  # near (and beyond) the reach limit
            d = rng.normal(size=2)
            ab = d / np.hypot(*d) * reach * rng.uniform(0.9, 1.05)
        elif kind == 2:  # q -> 0
            ab = ab * 10.0 ** rng.uniform(-12, -3)
        elif kind == 3:
            ab = np.zeros(2)
        elif kind == 4:  # large bending
            ab = rng.normal(size=2) * 0.05
        elif kind == 5:  # larger velocities, wrenches
            V, w, abd, tau = V * 20, w * 20, abd * 20, tau * 50
        if k == 7:
            V = np.array([1e200, 0.0, 0.0])  # overflows inside
        if k == 17:
            V = np.array([np.nan, 0.0, 0.0])
        if k == 27:
            abd = np.array([1e160, 1e160])  # (a ȧ + b ḃ)² overflows
        if k % 3 == 0:
            T = None
        else:
            T = float(rng.choice([rng.uniform(-5, 100), rng.uniform(0, 5), 1e4, -1.0,
                                  link.hanging_tension, float(link._tgrid[rng.integers(0, 1024)])
                                  if link.tension_dependent else 3.0]))
        if k == 37:
            T = math.nan
        yield R, V, w, ab, abd, tau, T


def main() -> int:
    """Compare every kernel with its reference; 1 if any decision differs."""
    rng = np.random.default_rng(2026)
    bad = 0
    for shape in ("clamped_free", "cubic", "tensioned"):
        for axial in ("second_order", "exact"):
            cm = ContactModel(RIG2, mode_shape=shape, axial_shortening=axial)
            link = cm.link
            M = model_arrays(cm)
            sf = ConstrainedStateFilter(cm)
            n = link.arclengths.size
            lam, lamb, md, out5, V3 = (np.empty(k) for k in (3, 3, 8, 5, 3))
            Re, H, r, J = np.empty(3), np.empty((3, 2)), np.empty((n, 3)), np.empty((n, 3, 2))
            st_count = np.zeros(4, int)
            dl = dlr = dmd = dcond = dT = 0.0
            dlink = dkin = dvel = dclamp = 0.0
            for R, V, w, ab, abd, tau, T in states(rng, cm):
                # -- solve
                try:
                    sol, _ = cm.solve_floats(R.ravel().tolist(), V.tolist(), w.tolist(), ab.tolist(),
                                               abd.tolist(), tau.tolist(), T)
                    ps = 0
                except ModelError as exc:
                    ps = status_of(exc)
                ks, cond, tout = km.solve(M, np.ascontiguousarray(R.ravel()), V, w, ab, abd, tau,
                                          0.0 if T is None else T, T is not None, lam, lamb, md)
                st_count[ks] += 1
                if ks != ps:
                    bad += 1
                    print(f"STATUS MISMATCH {shape}/{axial}: python {ps} kernel {ks} T={T} ab={ab}")
                    continue
                if ps == 0:
                    e = max(np.abs(lam - sol.lam).max(), np.abs(lamb - sol.lam_body).max())
                    big = np.abs(sol.lam).max()
                    if big < 1e6:  # absolute in N for physical states, relative for the overflowing ones
                        dl = max(dl, e)
                    dlr = max(dlr, e / max(1.0, big))
                    dmd = max(dmd, np.abs(md - sol.mu_dot).max() / max(1.0, np.abs(sol.mu_dot).max()))
                    dcond = max(dcond, abs(cond - sol.cond) / sol.cond)
                    dT = max(dT, abs(tout - sol.tension))
                # -- link kernels at the state's tension (or the hanging one)
                Tl = link.hanging_tension if T is None or not math.isfinite(T) else T
                a, b = float(ab[0]), float(ab[1])
                rho = a * a + b * b
                pc = link.dyn_coeffs(Tl)
                kc = km.dyn_coeffs(M, Tl)
                dlink = max(dlink, *(abs(x - y) / max(abs(x), 1e-300) for x, y in zip(pc, kc, strict=True)))
                if axial == "exact":
                    dlink = max(dlink, abs(link.dphi2_max(Tl) - km.dphi2_max(M, Tl)) / link.dphi2_max(Tl))
                    try:
                        pa, pok = link.dyn_axial(Tl, rho), True
                    except ModelError:
                        pok = False
                    kok = km.dyn_axial(M, Tl, rho, out5)
                    if pok != kok:
                        bad += 1
                        print(f"DYN_AXIAL MISMATCH {shape}: T={Tl} rho={rho}")
                    elif pok:
                        dlink = max(dlink, *(abs(x - y) / max(abs(x), 1e-300) if abs(x) > 1e-300 else abs(y)
                                             for x, y in zip(pa, out5, strict=True)))
                # tip_z_c, velocity
                try:
                    pv, pez = sf.velocity_floats([a, b], w.tolist(), abd.tolist(), Tl)
                    pz, pcc = sf.tip_z_c(Tl, [a, b])
                    pok = True
                except ModelError:
                    pok = False
                kok, kz, kcc = km.tip_z_c(M, Tl, a, b)
                kok2, kez = km.velocity(M, Tl, a, b, *w.tolist(), *abd.tolist(), V3)
                if not (pok == kok == kok2):
                    bad += 1
                    print(f"TIP MISMATCH {shape}/{axial}")
                elif pok:
                    dvel = max(dvel, abs(pz - kz), abs(pcc - kcc) / abs(pcc), abs(pez - kez),
                               np.abs(np.array(pv) - V3).max() / max(1.0, np.abs(pv).max()))
                # clamp_ab (also well beyond the reach)
                for sc in (1.0, 3.0):
                    pab = sf.clamp_ab(ab * sc, Tl)
                    kab = km.clamp_ab(M, Tl, a * sc, b * sc)
                    dclamp = max(dclamp, abs(pab[0] - kab[0]), abs(pab[1] - kab[1]))
                # kinematics
                try:
                    pk, pok = link.kinematics(Tl, ab), True
                except ModelError:
                    pok = False
                kok = km.kinematics(M, Tl, a, b, Re, H, r, J)
                if pok != kok:
                    bad += 1
                    print(f"KINEMATICS MISMATCH {shape}/{axial}")
                elif pok:
                    dkin = max(dkin, *(np.abs(x - y).max() for x, y in zip(pk, (Re, H, r, J), strict=True)))
            # interp_index on the grid, between, outside, NaN
            if link.tension_dependent:
                g = link._tgrid
                ts = np.r_[g, 0.5 * (g[1:] + g[:-1]), -1.0, 1e9, rng.uniform(0, g[-1], 2000), np.nan]
                for t in ts:
                    pi, pw = link._interp_index(float(t))
                    ki, kw = km.interp_index(M[1], float(t))
                    if pi != ki or not (pw == kw or (math.isnan(pw) and math.isnan(kw))):
                        bad += 1
                        print(f"INTERP MISMATCH t={t}: {pi, pw} vs {ki, kw}")
            print(f"{shape:>12}/{axial:<12} statuses ok/reach/input/result {st_count.tolist()}: "
                  f"|dλ| {dl:.2e} N (rel {dlr:.2e}), μ̇ rel {dmd:.2e}, cond rel {dcond:.2e}, |dT| {dT:.2e} N; "
                  f"coeffs/axial rel {dlink:.2e}, tip/velocity {dvel:.2e}, clamp {dclamp:.2e}, kinematics {dkin:.2e}")
    print("decision mismatches:", bad)
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())

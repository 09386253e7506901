"""A seeded random family of simulated recordings (issue 12, item 7).

``draw(index, seed)`` gives one recording's rig, the estimator's params file content (the rig as a
user would write it: P_C off by up to 0.5 mm, sometimes ``contact_point.auto``) and the
simulator's settings, drawn at random but deterministically from ``(seed, index)``. ``generate``
runs the MuJoCo reference rig (:mod:`flexmanip_estimator.sim`) and writes the bag plus a sidecar
JSON into a cache directory, keyed by a hash of the configuration and of the simulator's source, so
a cached recording is reused until either changes.

Split, fixed here: even indices are ``dev`` (develop and test on these), odd indices ``heldout``
(run once at the end, by the lead). ``static`` is one long hands-off recording at 3x the paper
rig's noise (the noise-bias test).
"""

from __future__ import annotations

import copy
import functools
import hashlib
import json
import math
import os
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from scipy.spatial.transform import Rotation

from flexmanip_estimator.params import flatten, load_params_file, params_document, params_section
from flexmanip_estimator.sim.cli import nest
from flexmanip_estimator.sim.config import SimSettings

REPO = Path(__file__).resolve().parents[2]
PAPER_RIG = REPO / "config" / "paper_rig.yaml"
DEFAULT_CACHE = REPO / "out" / "family"
FAMILY_SEED = 12
N_FAMILY = 24
GENERATOR_VERSION = 1        # bump when generate() changes what it writes (invalidates the cache)
G = 9.81
# the chain: finer than the bundled bags' N = 20 (same end-segment ratio 1.2^19): at N = 20 a vigorous run on
# a stiff heavy link differs from N = 40 by ~10 mN RMS in z (half the tightest target), at N = 28 by ~3.6 mN
N_SEGMENTS = 28
GROWTH = float((1.2**19) ** (1.0 / (N_SEGMENTS - 1)))

# the "paper rig" noise of issue 12's targets (F/T sigma, mocap position and rotation sigma)
REF_FT_SIGMA, REF_POS_SIGMA, REF_ROT_SIGMA_DEG = 0.02, 0.2e-3, 0.1

# ranges of the draw (the test checks every draw against these)
RANGES: dict[str, tuple[float, float]] = {
    "link.flexural_rigidity": (3.0e-4, 5.0e-3),
    "link.length": (0.15, 0.35),
    "link.mass": (0.0, 0.08),
    "body.mass": (0.8, 3.0),
    "mocap_rate": (100.0, 360.0),
    "pose_pos_sigma": (0.1e-3, 0.6e-3),
    "pose_rot_sigma_deg": (0.05, 0.3),
    "marker_sigma": (0.07e-3, 0.84e-3),
    "ft_rate": (500.0, 2000.0),
    "input_force_sigma": (0.01, 0.06),
    "pc_error": (0.0, 0.5e-3),
    "loss_duration": (0.020, 0.100),
    "occlusion_samples": (3.0, 60.0),
    "duration": (8.0, 10.0),
}
# the heavy sub-family (issue 21): its own seed and size, links of 60-120 g, h00.. (even dev, odd held-out); the
# 24 recordings above are not touched by it (their draws and cache keys are the same)
HEAVY_SEED = 2121
N_HEAVY = 8
HEAVY_LINK_MASS = (0.06, 0.12)
HEAVY_SETS = ("heavy_dev", "heavy_heldout")
# the long/soft sub-family (the z misses of long, soft links in vigorous motion): its own seed, L in the upper
# part and EI in the lower part (log) of the family's ranges, vigorous only, short recordings; l00.. all dev
# (a diagnosis set: nothing in it is held out)
LONG_SEED = 3131
N_LONG = 8
LONG_LENGTH = (0.30, 0.35)
LONG_EI = (3.0e-4, 1.2e-3)
LONG_DURATION = 5.0
LONG_SETS = ("long",)
MOCAP_RATES = (100, 120, 150, 180, 200, 240, 250, 300, 360)   # integers: the sim step divides both periods
FT_RATES = (500, 800, 1000, 1200, 1500, 2000)
# rigs a user would have, each in both halves: index // 2 for index < 6
ARCHETYPES = ("stiff_2kg_short", "heavy_link", "massless_link")
RIG_KEYS = ("body.mass", "body.size", "body.inertia", "body.first_moment", "link.length", "link.diameter",
            "link.flexural_rigidity", "link.mass", "contact_point.position", "contact_point.auto",
            "input_ft.pose_in_body", "markers.arclengths")


def split(index: int) -> str:
    """``dev`` (even index) or ``heldout`` (odd): fixed, never by content."""
    return "dev" if index % 2 == 0 else "heldout"


def indices(which: str, n: int = N_FAMILY) -> list[int]:
    """Indices of a set: dev, heldout or all."""
    if which == "all":
        return list(range(n))
    if which not in ("dev", "heldout"):
        raise ValueError(f"unknown set {which!r}")
    return [i for i in range(n) if split(i) == which]


@dataclass
class Draw:
    """One recording of the family: the true rig, the estimator's params, the simulator's settings."""

    name: str
    index: int | None                 # None: the static recording
    set: str                          # dev | heldout | static
    rig: dict[str, Any]               # flat params of the TRUE rig (what the simulator runs)
    params: dict[str, Any]            # flat estimator params (as the user gives them: P_C error, auto)
    sim: SimSettings
    meta: dict[str, Any] = field(default_factory=dict)

    def noise_factor(self) -> float:
        """max(F/T, mocap position, mocap rotation sigma / the paper rig's), clipped to [1, 3]."""
        return noise_factor(self.sim)

    def key(self) -> str:
        """Hash of everything that determines the bag: the true rig, the sim settings, the simulator's source.

        Not the estimator's params: they are rewritten on every use, so a new estimator parameter or
        default does not regenerate the recordings.
        """
        doc = {"rig": self.rig, "sim": self.sim.to_dict(), "code": code_hash()}
        return hashlib.sha256(json.dumps(doc, sort_keys=True, default=float).encode()).hexdigest()[:12]

    def summary(self) -> str:
        """One-line rig summary for tables."""
        r, ss = self.rig, self.sim.sensors
        mk = "no-mk" if not ss.markers else ("auto" if self.params["contact_point.auto"] else "mk")
        return (f"m{r['body.mass']:.2f} L{r['link.length']:.3f} EI{r['link.flexural_rigidity']:.1e} "
                f"ml{1e3 * r['link.mass']:.0f}g {ss.mocap_rate:.0f}/{ss.ft_rate:.0f}Hz "
                f"{ss.twist_method[0]}{'f' if ss.twist_lowpass_hz > 0 else ''}-{self.sim.twist_frame[0]} {mk} "
                f"{self.sim.scenario[0]}")


def noise_factor(s: SimSettings) -> float:
    """Noise relative to the paper rig (F/T 0.02 N, mocap 0.2 mm / 0.1 deg), max of the three, in [1, 3]."""
    ss = s.sensors
    k = ss.noise_scale
    r = max(k * ss.input_force_sigma / REF_FT_SIGMA, k * ss.pose_pos_sigma / REF_POS_SIGMA,
            k * ss.pose_rot_sigma_deg / REF_ROT_SIGMA_DEG)
    return float(min(3.0, max(1.0, r)))


@functools.cache
def code_hash() -> str:
    """Hash of the simulator's source (a change to the sim regenerates the cache)."""
    h = hashlib.sha256(str(GENERATOR_VERSION).encode())
    for p in sorted((REPO / "flexmanip_estimator" / "sim").glob("*.py")):
        h.update(p.name.encode())
        h.update(p.read_bytes())
    return h.hexdigest()[:16]


def _base_params() -> dict[str, Any]:
    """The shipped params file (``config/paper_rig.yaml``) as written, flat.

    The user copies it and puts the rig in; what it leaves out takes the estimator's defaults when loaded.
    """
    load_params_file(PAPER_RIG)                     # valid as shipped
    doc = yaml.safe_load(PAPER_RIG.read_text(encoding="utf-8"))
    sec = params_section(doc)
    if sec is None:
        raise ValueError("config/paper_rig.yaml has no ros__parameters section")
    return flatten(sec)


def _inertia(rng: np.random.Generator, m: float, size: np.ndarray, com: np.ndarray,
             max_tilt_deg: float) -> list[float]:
    """Full inertia about the body origin of a box-ish body.

    Principal moments of a box with shrunken (mass-concentrated) dimensions, so always a real mass
    distribution; principal axes tilted at random; shifted from the CoM to the origin (parallel axes).
    """
    eff = size * rng.uniform(0.55, 1.0, size=3)            # a real mass distribution inside the box
    a, b, c = eff
    principal = m / 12.0 * np.array([b * b + c * c, a * a + c * c, a * a + b * b])
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    R = Rotation.from_rotvec(axis * np.deg2rad(rng.uniform(0.3, 1.0) * max_tilt_deg)).as_matrix()
    I_c = R @ np.diag(principal) @ R.T
    I_o = I_c + m * (float(com @ com) * np.eye(3) - np.outer(com, com))
    I_o = 0.5 * (I_o + I_o.T)
    return [float(x) for x in I_o.reshape(-1)]


def _losses(rng: np.random.Generator, start: float, stop: float, n: int) -> list[list[float]]:
    """``n`` non-overlapping tracking losses of 20-100 ms in [start, stop], >= 0.8 s apart."""
    out: list[list[float]] = []
    for _ in range(50 * n):
        if len(out) == n:
            break
        t0 = float(rng.uniform(start, stop))
        dur = float(rng.uniform(*RANGES["loss_duration"]))
        if all(abs(t0 - a) > 0.8 + dur for a, _ in out):
            out.append([t0, t0 + dur])
    return sorted(out)


def _draw_once(index: int, rng: np.random.Generator, seed: int, *, heavy: bool = False, long: bool = False) -> Draw:
    arche = ("heavy_sub_family" if heavy else "long_sub_family" if long
             else (ARCHETYPES[index // 2] if index < 2 * len(ARCHETYPES) else ""))
    # --- body: mass, box, CoM offset, full inertia
    m = float(rng.uniform(1.9, 2.1) if arche == "stiff_2kg_short" else rng.uniform(*RANGES["body.mass"]))
    size = np.array([rng.uniform(0.09, 0.22), rng.uniform(0.08, 0.20), rng.uniform(0.06, 0.14)])
    com = np.array([rng.uniform(-5e-3, 5e-3), rng.uniform(-5e-3, 5e-3), rng.uniform(-0.2, 0.05) * size[2]])
    inertia = _inertia(rng, m, size, com, max_tilt_deg=40.0 if arche == "stiff_2kg_short" else 30.0)
    # --- link
    if arche == "stiff_2kg_short":
        L = float(rng.uniform(0.17, 0.19))
        ei = float(np.exp(rng.uniform(np.log(2.0e-3), np.log(5.0e-3))))
    elif long:  # the same two draws as the family's, in the long/soft corner of its ranges
        L = float(rng.uniform(*LONG_LENGTH))
        ei = float(np.exp(rng.uniform(*np.log(LONG_EI))))
    else:
        L = float(rng.uniform(*RANGES["link.length"]))
        ei = float(np.exp(rng.uniform(*np.log(RANGES["link.flexural_rigidity"]))))
    if heavy:
        ml = float(rng.uniform(*HEAVY_LINK_MASS))  # the one draw in place of the family's link mass
    elif arche == "heavy_link":
        ml = float(rng.uniform(0.07, 0.08))
    elif arche == "massless_link":
        ml = 0.0
    else:
        ml = float(rng.uniform(*RANGES["link.mass"]))
    if ml > 0:
        rho = rng.uniform(1200.0, 7800.0)                   # plastic .. steel (link + end-effector lumped)
        diam = float(np.clip(np.sqrt(4.0 * ml / (np.pi * rho * L)), 3e-3, 12e-3))
    else:
        diam = float(rng.uniform(3e-3, 8e-3))
    arcs = [L, float(rng.uniform(0.4, 0.6) * L)]
    # --- contact point (world) and the F/T mount (any orientation, on or below the body)
    pc = np.array([rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), rng.uniform(0.3, 1.5)])
    ft_pos = [float(rng.uniform(-0.5, 0.5) * size[0]), float(rng.uniform(-0.5, 0.5) * size[1]),
              float(-0.5 * size[2] - rng.uniform(0.0, 0.04))]
    ft_q = Rotation.random(random_state=rng).as_quat()
    ft_q = ft_q if ft_q[3] >= 0 else -ft_q
    rig = {
        "body.mass": m, "body.size": [float(x) for x in size], "body.inertia": inertia,
        "body.first_moment": [float(x) for x in m * com], "link.length": L, "link.diameter": diam,
        "link.flexural_rigidity": ei, "link.mass": ml, "contact_point.position": [float(x) for x in pc],
        "contact_point.auto": False, "input_ft.pose_in_body": ft_pos + [float(x) for x in ft_q],
        "markers.arclengths": arcs,
    }
    # --- sensors: one noise level k (x the paper rig's), each sigma jittered about it
    k = float(np.exp(rng.uniform(np.log(0.5), np.log(3.0))))

    def sig(ref: float, key: str) -> float:
        return float(np.clip(k * ref * rng.uniform(0.8, 1.2), *RANGES[key]))

    scenario = str(rng.choice(["gentle", "vigorous"]))     # drawn always (the family's draws stay the same)
    s = SimSettings(scenario="vigorous" if long else scenario, storage="mcap",
                    duration=float(rng.uniform(*RANGES["duration"])), hands_off=float(rng.uniform(0.5, 1.0)),
                    ramp=float(rng.uniform(0.5, 1.0)), settle_time=1.5, settle_damping=0.1,
                    n_segments=N_SEGMENTS, growth=GROWTH,
                    seed=int(rng.integers(1, 2**31 - 1)), twist_frame=str(rng.choice(["body", "world"])))
    ss = s.sensors
    ss.mocap_rate = float(rng.choice(MOCAP_RATES))
    ss.ft_rate = float(rng.choice(FT_RATES))
    ss.pose_pos_sigma = sig(REF_POS_SIGMA, "pose_pos_sigma")
    ss.pose_rot_sigma_deg = sig(REF_ROT_SIGMA_DEG, "pose_rot_sigma_deg")
    ss.marker_sigma = float(np.clip(ss.pose_pos_sigma * rng.uniform(0.7, 1.4), *RANGES["marker_sigma"]))
    ss.input_force_sigma = sig(REF_FT_SIGMA, "input_force_sigma")
    ss.input_torque_sigma = float(ss.input_force_sigma * rng.uniform(0.015, 0.035))   # ~ force sigma x 2.5 cm
    ss.contact_force_sigma = ss.input_force_sigma
    ss.contact_torque_sigma = ss.input_torque_sigma
    ss.input_force_bias = [0.0, 0.0, 0.0]               # tare off: the scorer runs with --tare-window 0
    ss.input_torque_bias = [0.0, 0.0, 0.0]
    lo = float(rng.uniform(1e-3, 5e-3))
    ss.mocap_delay = [lo, lo + float(rng.uniform(1e-3, 5e-3))]
    lo = float(rng.uniform(0.2e-3, 0.8e-3))
    ss.ft_delay = [lo, lo + float(rng.uniform(0.2e-3, 0.8e-3))]
    ss.twist_method = str(rng.choice(["lsq", "central", "backward"]))
    ss.twist_half_window = int(rng.integers(2, 5))
    if rng.uniform() < 0.6:
        ss.twist_lowpass_hz = float(rng.uniform(20.0, 40.0))
        ss.twist_lowpass_order = int(rng.integers(1, 3))
    # markers: occlusion bursts of 3-60 samples, one marker or both
    if rng.uniform() < 0.75:
        ss.occlusion = True
        ss.occlusion_rate = float(rng.uniform(0.3, 1.0))
        ss.occlusion_duration = [RANGES["occlusion_samples"][0] / ss.mocap_rate,
                                 RANGES["occlusion_samples"][1] / ss.mocap_rate]
        ss.occlusion_both = float(rng.uniform(0.2, 0.4))
    # tracking losses after the hands-off start, a few per recording
    n_loss = int(rng.choice([0, 1, 2, 3], p=[0.15, 0.35, 0.3, 0.2]))
    ss.tracking_losses = _losses(rng, s.hands_off + 0.3, s.duration - 0.5, n_loss)
    # --- the hand: amplitudes scaled to the rig's weight, capped so the link stays well in tension
    W = (m + ml) * G
    paper_w = 1.3922 * G                                 # the bundled bags' rig (1.377 kg + 15.2 g)
    from flexmanip_estimator.sim.scenarios import SPECS

    sp = SPECS[s.scenario]
    fs = W / paper_w * float(rng.uniform(0.6, 1.1))
    up = (sp.vertical + 0.6 * sp.push_force) * fs        # worst upward push (pushes have |dz| <= 0.6)
    side = (math.sqrt(2.0) * sp.lateral + sp.push_force) * fs
    fs *= min(1.0, 0.3 * W / up, 0.35 * W / side)
    s.force_scale = float(fs)
    s.torque_scale = float(fs * rng.uniform(0.7, 1.3))
    # --- what the user tells the estimator: the shipped file with the rig's numbers, P_C measured
    params = {**_base_params(), **copy.deepcopy(rig)}
    err = rng.normal(size=3)
    err *= rng.uniform(*RANGES["pc_error"]) / np.linalg.norm(err)
    params["contact_point.position"] = [float(x) for x in pc + err]
    meta = {"archetype": arche, "noise_level": k, "pc_error_m": float(np.linalg.norm(err)), "seed": seed,
            "weight_N": W}
    if long:
        s.duration = LONG_DURATION
        s.sensors.tracking_losses = [t for t in s.sensors.tracking_losses if t[1] < LONG_DURATION - 0.5]
        return Draw(name=f"l{index:02d}", index=index, set="long", rig=rig, params=params, sim=s.check(), meta=meta)
    if heavy:
        return Draw(name=f"h{index:02d}", index=index, set=f"heavy_{split(index)}", rig=rig, params=params,
                    sim=s.check(), meta=meta)
    return Draw(name=f"f{index:02d}", index=index, set=split(index), rig=rig, params=params, sim=s.check(),
                meta=meta)


def _plan(seed: int, n: int) -> tuple[set[int], set[int]]:
    """Which indices have no marker topic (~15 %) and which use ``contact_point.auto``: 2 of each per half."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x9A1]))
    no_markers: set[int] = set()
    auto: set[int] = set()
    for which in ("dev", "heldout"):
        ids = [i for i in indices(which, n) if i >= 2 * len(ARCHETYPES)]
        pick = rng.permutation(ids)
        no_markers |= {int(i) for i in pick[:2]}
        auto |= {int(i) for i in pick[2:4]}
    return no_markers, auto


def check_draw(d: Draw) -> str | None:
    """Why the MuJoCo rig cannot simulate this draw accurately (or it is not physical), else None."""
    r = d.rig
    W = d.meta["weight_N"]
    # the chain's first segment must resolve the tension boundary layer sqrt(EI / T) at the clamp (T up to
    # 1.5 W in motion); geometric grading as sim.rigmodel.segment_lengths
    g, n = d.sim.growth, d.sim.n_segments
    l0 = r["link.length"] / float(np.sum(g ** np.arange(n)))
    if l0 > 0.5 * math.sqrt(r["link.flexural_rigidity"] / (1.5 * W)):
        return "first link segment coarser than half the tension boundary layer"
    # hanging at rest: the CoM offset must not bend the link more than a few degrees
    c = np.asarray(r["body.first_moment"]) / r["body.mass"]
    if np.hypot(c[0], c[1]) > 0.05 * r["link.length"]:
        return "lateral CoM offset bends the resting link too far"
    inertia = np.asarray(r["body.inertia"]).reshape(3, 3)
    if np.linalg.eigvalsh(inertia).min() <= 0:
        return "inertia not positive definite"
    return None


def draw(index: int, seed: int = FAMILY_SEED, *, n: int = N_FAMILY) -> Draw:
    """Recording ``index`` of the family of ``seed`` (deterministic); redrawn while :func:`check_draw` refuses."""
    if not 0 <= index < n:
        raise ValueError(f"index {index} outside the family (0..{n - 1})")
    no_markers, auto = _plan(seed, n)
    rejected: list[str] = []
    for attempt in range(20):
        rng = np.random.default_rng(np.random.SeedSequence([seed, index, attempt]))
        d = _draw_once(index, rng, seed)
        if index in no_markers:
            d.sim.sensors.markers = False
            d.sim.sensors.occlusion = False
        if index in auto:
            d.params["contact_point.auto"] = True
        why = check_draw(d)
        if why is None:
            d.meta["rejected"] = rejected
            return d
        rejected.append(why)
    raise RuntimeError(f"family draw {index}: no admissible rig in 20 attempts ({rejected[-1]})")


def _sub_family_draw(what: str, index: int, n: int, seed: int, tag: int, **kind: bool) -> Draw:
    """Draw ``index`` of a sub-family (``kind``: :func:`_draw_once`'s heavy / long), redrawn as :func:`draw`."""
    if not 0 <= index < n:
        raise ValueError(f"index {index} outside the {what} sub-family (0..{n - 1})")
    rejected: list[str] = []
    for attempt in range(20):
        rng = np.random.default_rng(np.random.SeedSequence([seed, tag, index, attempt]))
        d = _draw_once(index, rng, seed, **kind)
        why = check_draw(d)
        if why is None:
            d.meta["rejected"] = rejected
            return d
        rejected.append(why)
    raise RuntimeError(f"{what} draw {index}: no admissible rig in 20 attempts ({rejected[-1]})")


def draw_heavy(index: int, seed: int = HEAVY_SEED) -> Draw:
    """Recording ``index`` of the heavy sub-family (links of 60-120 g; markers always; redrawn as :func:`draw`)."""
    return _sub_family_draw("heavy", index, N_HEAVY, seed, 0x4EA7, heavy=True)


def draw_long(index: int, seed: int = LONG_SEED) -> Draw:
    """Recording ``index`` of the long/soft sub-family (vigorous, short; redrawn as :func:`draw`).

    L in :data:`LONG_LENGTH`, EI in :data:`LONG_EI` (log-uniform), :data:`LONG_DURATION` s, markers always.
    """
    return _sub_family_draw("long", index, N_LONG, seed, 0x1096, long=True)


def paper_rig_draw(name: str, set_name: str, s: SimSettings, *, archetype: str, noise_level: float, seed: int,
                   sigmas: tuple[float, float, float, float, float]) -> Draw:
    """A recording of the paper rig (P_C exact, no F/T bias, mocap 240 Hz, F/T 1 kHz) with the given sim settings.

    ``sigmas``: pose position (m), pose rotation (deg), markers (m), F/T force (N) and torque (N m) noise.
    """
    base = _base_params()
    rig = {k: copy.deepcopy(base[k]) for k in RIG_KEYS}
    ss = s.sensors
    ss.mocap_rate, ss.ft_rate = 240.0, 1000.0
    ss.pose_pos_sigma, ss.pose_rot_sigma_deg, ss.marker_sigma = sigmas[:3]
    ss.input_force_sigma = ss.contact_force_sigma = sigmas[3]
    ss.input_torque_sigma = ss.contact_torque_sigma = sigmas[4]
    ss.input_force_bias = [0.0, 0.0, 0.0]
    ss.input_torque_bias = [0.0, 0.0, 0.0]
    W = (rig["body.mass"] + rig["link.mass"]) * G
    return Draw(name=name, index=None, set=set_name, rig=rig, params={**base, **rig}, sim=s.check(),
                meta={"archetype": archetype, "noise_level": noise_level, "pc_error_m": 0.0, "seed": seed,
                      "weight_N": W, "rejected": []})


def draw_static(seed: int = FAMILY_SEED) -> Draw:
    """The long static recording: the paper rig, hands off for 40 s, 3x its noise, P_C exact."""
    s = SimSettings(scenario="static", storage="mcap", duration=40.0, hands_off=1.0, ramp=0.5, settle_time=1.5,
                    settle_damping=0.1, seed=int(np.random.default_rng([seed, 0x57A7]).integers(1, 2**31 - 1)))
    return paper_rig_draw("static", "static", s, archetype="paper_rig_static", noise_level=3.0, seed=seed,
                          sigmas=(0.6e-3, 0.3, 0.6e-3, 0.06, 1.5e-3))


def draws(which: str, seed: int = FAMILY_SEED, n: int = N_FAMILY) -> list[Draw]:
    """The draws of a set: dev, heldout, all, static, heavy_dev, heavy_heldout (:data:`HEAVY_SEED`), long."""
    if which == "static":
        return [draw_static(seed)]
    if which in HEAVY_SETS:  # the heavy sub-family has its own seed
        return [draw_heavy(i) for i in indices(which.removeprefix("heavy_"), N_HEAVY)]
    if which in LONG_SETS:  # the long/soft sub-family has its own seed
        return [draw_long(i) for i in range(N_LONG)]
    return [draw(i, seed, n=n) for i in indices(which, n)]


# ---------------------------------------------------------------------------------------------- generation
def paths(d: Draw, cache: str | Path = DEFAULT_CACHE) -> dict[str, Path]:
    """Where a draw's recording lives in the cache (bag folder and its side files)."""
    base = Path(cache) / f"{d.name}-{d.key()}"
    return {"bag": base, "params": Path(f"{base}.params.yaml"), "sim": Path(f"{base}.sim.yaml"),
            "rig": Path(f"{base}.rig.yaml"), "sidecar": Path(f"{base}.family.json")}


def _params_yaml(flat: dict[str, Any], header: str) -> str:
    return header + yaml.safe_dump(params_document(nest(flat)), sort_keys=False)


def _write_params(d: Draw, p: dict[str, Path]) -> None:
    """The estimator's params file of ``d`` (rewritten when the shipped file changed)."""
    text = _params_yaml(d.params, f"# Estimator params of the family recording {d.name}: config/paper_rig.yaml "
                                  "with the rig's numbers (P_C as the user measured it).\n")
    if not p["params"].exists() or p["params"].read_text(encoding="utf-8") != text:
        p["params"].write_text(text, encoding="utf-8")


def _loss_stamps(d: Draw, meas: Any, epoch_ns: int) -> list[dict[str, Any]]:
    """Per tracking loss: the mocap gap (last frame before, first after) and the first twist after, ns."""
    out = []
    mc = np.asarray(meas.mc_stamp)
    tw = np.asarray(meas.tw_stamp)
    for t0, t1 in d.sim.sensors.tracking_losses:
        before = mc[mc < t0]
        after = mc[mc > t1]
        tw_after = tw[tw > t1]
        if before.size == 0 or after.size == 0:
            continue
        out.append({"t0_s": t0, "t1_s": t1,
                    "last_before_ns": epoch_ns + round(float(before[-1]) * 1e9),
                    "first_after_ns": epoch_ns + round(float(after[0]) * 1e9),
                    "first_twist_after_ns": (epoch_ns + round(float(tw_after[0]) * 1e9)) if tw_after.size else None})
    return out


def generate(d: Draw, cache: str | Path = DEFAULT_CACHE, *, force: bool = False) -> dict[str, Any]:
    """Simulate and record ``d`` into the cache unless a recording with the same key is there; the sidecar."""
    from flexmanip_estimator.rig import RigParams
    from flexmanip_estimator.sim.recorder import build_messages, write_bag
    from flexmanip_estimator.sim.rigmodel import auto_timestep
    from flexmanip_estimator.sim.sensors import measure
    from flexmanip_estimator.sim.simulate import run

    p = paths(d, cache)
    if p["sidecar"].exists() and p["bag"].exists() and not force:
        _write_params(d, p)
        return json.loads(p["sidecar"].read_text(encoding="utf-8"))
    t0 = time.perf_counter()
    Path(cache).mkdir(parents=True, exist_ok=True)
    # written under a private folder and moved in whole, so a half-written bag is never taken for a cached one
    tmp_dir = Path(cache) / f".tmp-{os.getpid()}"
    tmp = tmp_dir / p["bag"].name
    for q in (p["bag"], tmp):
        if q.exists():
            shutil.rmtree(q)
    tmp_dir.mkdir(parents=True, exist_ok=True)
    rig = RigParams.from_params(d.rig)
    truth = run(rig, d.sim)
    meas = measure(truth, d.sim)
    msgs = build_messages(truth, meas, epoch=d.sim.epoch, truth_topics=True,
                          input_stride=d.sim.truth_input_stride, mocap_stride=d.sim.truth_mocap_stride)
    counts = write_bag(tmp, msgs, storage=d.sim.storage)
    epoch_ns = round(d.sim.epoch * 1e9)
    W = d.meta["weight_N"]
    hands = truth.ft_t < d.sim.hands_off
    checks: dict[str, Any] = {
        "dt": float(truth.dt) if truth.dt else float(auto_timestep(d.sim)),
        "lam_z_max_over_weight": float(truth.lam[:, 2].max() / W),        # < 0: the link pulls (tension)
        "tip_lateral_max_over_L": float(truth.tip_lateral.max() / d.rig["link.length"]),
        "hands_off_lam_std": float(np.std(truth.lam[hands], axis=0).max()) if hands.any() else None,
        "hands_off_lam_mean_z_over_weight": float(truth.lam[hands, 2].mean() / W) if hands.any() else None,
        "lateral_std": [float(x) for x in np.std(truth.lam[:, :2], axis=0)],
        "finite": bool(np.isfinite(truth.lam).all()),
    }
    problems = []
    if not checks["finite"]:
        problems.append("non-finite truth")
    if checks["lam_z_max_over_weight"] > -0.2:
        problems.append("link tension below 20 % of the weight (near slack / buckling)")
    if checks["tip_lateral_max_over_L"] > 0.5:
        problems.append("link bent beyond half its length")
    sidecar = {
        "name": d.name, "index": d.index, "set": d.set, "key": d.key(), "seed": d.meta.get("seed"),
        "summary": d.summary(), "archetype": d.meta.get("archetype"), "noise_factor": d.noise_factor(),
        "noise_level": d.meta.get("noise_level"), "pc_error_m": d.meta.get("pc_error_m"),
        "contact_point_auto": bool(d.params["contact_point.auto"]), "markers": bool(d.sim.sensors.markers),
        "twist": {"method": d.sim.sensors.twist_method, "frame": d.sim.twist_frame,
                  "lowpass_hz": d.sim.sensors.twist_lowpass_hz, "lowpass_order": d.sim.sensors.twist_lowpass_order},
        "sigmas": {"ft_force": d.sim.sensors.input_force_sigma, "pose_pos": d.sim.sensors.pose_pos_sigma,
                   "pose_rot_deg": d.sim.sensors.pose_rot_sigma_deg, "marker": d.sim.sensors.marker_sigma},
        "rates": {"mocap": d.sim.sensors.mocap_rate, "ft": d.sim.sensors.ft_rate},
        "epoch_ns": epoch_ns, "first_ft_ns": epoch_ns + round(float(truth.ft_t[0]) * 1e9),
        "n_ft": int(truth.ft_t.size), "tracking_losses": _loss_stamps(d, meas, epoch_ns),
        "marker_nan_fraction": float(np.isnan(meas.markers[..., 0]).mean()) if meas.markers.size else 0.0,
        "counts": counts, "checks": checks, "problems": problems, "rejected_draws": d.meta.get("rejected", []),
        "generate_seconds": None,
    }
    tmp.rename(p["bag"])
    shutil.rmtree(tmp_dir, ignore_errors=True)
    _write_params(d, p)
    p["rig"].write_text(_params_yaml({**d.params, **d.rig}, f"# TRUE rig of the family recording {d.name}.\n"),
                        encoding="utf-8")
    d.sim.save(p["sim"])
    sidecar["generate_seconds"] = time.perf_counter() - t0
    p["sidecar"].write_text(json.dumps(sidecar, indent=1), encoding="utf-8")   # last: marks the entry complete
    return sidecar


# ---------------------------------------------------------------------------------------------- sim accuracy
SIM_RMS_TOL = 5.0e-3        # N per axis: a quarter of the tightest RMSE target
SIM_MAX_TOL = 0.05          # N


def sim_accuracy(d: Draw, *, seconds: float = 2.0) -> dict[str, Any]:
    """The draw's discretisation against a finer one (N = 40, same end-segment ratio, dt / 2).

    On a short burst of its scenario at full amplitude: per-axis RMS and max of the truth-λ difference, and
    whether both are within :data:`SIM_RMS_TOL` / :data:`SIM_MAX_TOL` (the rig simulates the draw accurately).
    """
    import dataclasses

    from flexmanip_estimator.rig import RigParams
    from flexmanip_estimator.sim.convergence import graded_growth
    from flexmanip_estimator.sim.rigmodel import auto_timestep
    from flexmanip_estimator.sim.simulate import run

    base = dataclasses.replace(d.sim, duration=seconds, hands_off=0.1, ramp=0.3, settle_time=0.3,
                               scenario="vigorous" if d.sim.scenario == "static" else d.sim.scenario)
    end_ratio = d.sim.growth ** (d.sim.n_segments - 1)
    fine = dataclasses.replace(base, n_segments=40, growth=graded_growth(40, end_ratio),
                               timestep=auto_timestep(base) / 2.0)
    rig = RigParams.from_params(d.rig)
    t0 = time.perf_counter()
    a, b = run(rig, base), run(rig, fine)
    e = a.lam - b.lam
    rms = np.sqrt(np.mean(e * e, axis=0))
    mx = np.abs(e).max(axis=0)
    return {"name": d.name, "dt": a.dt, "rms": rms.tolist(), "max": mx.tolist(),
            "accurate": bool(rms.max() <= SIM_RMS_TOL and mx.max() <= SIM_MAX_TOL),
            "tip_lateral_max_over_L": float(a.tip_lateral.max() / d.rig["link.length"]),
            "seconds": time.perf_counter() - t0}

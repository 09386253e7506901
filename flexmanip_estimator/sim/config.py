"""Simulator-only settings (never part of the estimator's params table).

The rig itself comes from the estimator's params file (:class:`RigParams`); everything
else the reference simulator needs (discretisation, material, sensors, scenario) lives in
:class:`SimSettings`, which round-trips through a small YAML file (``bags/<name>.sim.yaml``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

SCENARIOS = ("gentle", "vigorous", "occluded_noisy", "static")
TWIST_METHODS = ("lsq", "central", "backward")
STORAGES = ("mcap", "sqlite3")
TWIST_FRAMES = ("body", "world")


@dataclass
class SensorSettings:
    """Noise, rates and delays of the simulated sensors (SI units, seconds)."""

    mocap_rate: float = 240.0
    ft_rate: float = 1000.0
    pose_pos_sigma: float = 0.2e-3
    pose_rot_sigma_deg: float = 0.05
    marker_sigma: float = 0.2e-3
    twist_half_window: int = 3          # least-squares slope over 2h+1 poses, stamped at the centre
    input_force_sigma: float = 0.02
    input_torque_sigma: float = 0.5e-3
    input_force_bias: list[float] = field(default_factory=lambda: [0.15, -0.22, 0.27])
    input_torque_bias: list[float] = field(default_factory=lambda: [2.0e-3, -3.0e-3, 1.5e-3])
    contact_force_sigma: float = 0.02
    contact_torque_sigma: float = 0.5e-3
    mocap_delay: list[float] = field(default_factory=lambda: [3.0e-3, 8.0e-3])   # uniform jitter range
    ft_delay: list[float] = field(default_factory=lambda: [0.5e-3, 1.0e-3])
    noise_scale: float = 1.0            # multiplies every sigma (the occluded_noisy bag uses 3)
    occlusion: bool = False
    occlusion_rate: float = 0.6         # bursts per second per marker
    occlusion_duration: list[float] = field(default_factory=lambda: [0.020, 0.200])
    # --- options of the validation family (the defaults reproduce the bundled bags exactly)
    occlusion_both: float = 0.0         # probability that a burst hides every marker, not just one
    # twist: lsq = least-squares slope over 2h+1 poses stamped at the centre (published when the last
    # pose is in); central = (p[i+1] - p[i-1]) / (t[i+1] - t[i-1]) stamped at i; backward =
    # (p[i] - p[i-1]) / (t[i] - t[i-1]) stamped at i, published with pose i (what many trackers do)
    twist_method: str = "lsq"
    twist_lowpass_hz: float = 0.0       # causal Butterworth low-pass on the twist (0: none)
    twist_lowpass_order: int = 1        # 1 or 2
    markers: bool = True                # False: no marker topic at all
    # tracking losses: [t0, t1] intervals (s since the recording start) with no pose / twist /
    # markers message at all; the tracker restarts its difference (and filter) after each
    tracking_losses: list[list[float]] = field(default_factory=list)


@dataclass
class SimSettings:
    """Everything about a simulated run that is not the rig."""

    # link discretisation (geometric grading, shortest segment at the clamp)
    n_segments: int = 20
    growth: float = 1.2                  # l_{i+1} / l_i
    link_density: float | None = None    # kg/m^3; None: from link.mass (near-massless if link.mass == 0)
    damping_time: float = 2.0e-4         # Kelvin-Voigt time: joint damping = damping_time * stiffness
    armature: float = 2.0e-8             # kg m^2 per bending hinge (tames the clamp's stiff modes)
    timestep: float = 0.0                # s; 0: auto (1 / lcm(ft_rate, mocap_rate), halved until <= max_timestep)
    max_timestep: float = 2.0e-4
    eq_timeconst: float = 0.0            # connect solref time constant; 0: 2 * timestep (the safe minimum)
    settle_time: float = 1.5             # s of zero wrench before recording
    # velocity damping time constant (s) during the settle only (0: none); a body whose CoM is off the
    # link axis starts tilted from straight hanging and would otherwise still swing when recording starts
    settle_damping: float = 0.0
    # run
    scenario: str = "gentle"
    duration: float = 22.0
    hands_off: float = 1.5               # s of zero handle wrench at the start of the recording
    ramp: float = 1.5                    # s of smooth ramp-in after hands_off
    seed: int = 1
    force_scale: float = 1.0             # multiplies the scenario's force amplitudes (rigs of other weights)
    torque_scale: float = 1.0            # multiplies its torque amplitudes
    twist_frame: str = "body"
    storage: str = "mcap"
    epoch: float = 1.7e9                 # ROS time of the first recorded sample, s
    truth: bool = True
    truth_input_stride: int = 1          # /truth/input_wrench every k-th F/T sample (bag size)
    truth_mocap_stride: int = 1          # /truth/body/* and /truth/arm/markers every k-th mocap frame
    sensors: SensorSettings = field(default_factory=SensorSettings)

    def check(self) -> SimSettings:
        """Raise ValueError on an inadmissible setting; return self."""
        if self.n_segments < 2:
            raise ValueError("sim setting 'n_segments' must be >= 2")
        if self.growth <= 0:
            raise ValueError("sim setting 'growth' must be > 0")
        if self.scenario not in SCENARIOS:
            raise ValueError(f"sim setting 'scenario' must be one of {list(SCENARIOS)}")
        if self.storage not in STORAGES:
            raise ValueError(f"sim setting 'storage' must be one of {list(STORAGES)}")
        if self.twist_frame not in TWIST_FRAMES:
            raise ValueError(f"sim setting 'twist_frame' must be one of {list(TWIST_FRAMES)}")
        if self.duration <= self.hands_off:
            raise ValueError("sim setting 'duration' must exceed 'hands_off'")
        ss = self.sensors
        if ss.twist_method not in TWIST_METHODS:
            raise ValueError(f"sim setting 'sensors.twist_method' must be one of {list(TWIST_METHODS)}")
        if ss.twist_lowpass_order not in (1, 2) or ss.twist_lowpass_hz < 0:
            raise ValueError("sim settings 'sensors.twist_lowpass_*': order 1 or 2, cut-off >= 0")
        if not 0.0 <= ss.occlusion_both <= 1.0:
            raise ValueError("sim setting 'sensors.occlusion_both' must be in [0, 1]")
        if self.settle_damping < 0 or self.force_scale < 0 or self.torque_scale < 0:
            raise ValueError("sim settings 'settle_damping', 'force_scale', 'torque_scale' must be >= 0")
        return self

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (YAML-serialisable)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> SimSettings:
        """Inverse of :meth:`to_dict`; unknown keys raise ValueError."""
        d = dict(d)
        sensors = d.pop("sensors", {}) or {}
        known = {f.name for f in dataclasses.fields(cls)}
        bad = set(d) - known
        sknown = {f.name for f in dataclasses.fields(SensorSettings)}
        bad |= {f"sensors.{k}" for k in set(sensors) - sknown}
        if bad:
            raise ValueError(f"unknown sim settings: {sorted(bad)}")
        return cls(**d, sensors=SensorSettings(**sensors)).check()

    def save(self, path: str | Path) -> None:
        """Write as YAML (the validation family's options only when set: old settings files stay identical)."""
        d = self.to_dict()
        for keys, ref in ((_NEW_SIM_KEYS, dataclasses.asdict(SimSettings())),
                          (_NEW_SENSOR_KEYS, dataclasses.asdict(SensorSettings()))):
            node = d if ref.get("sensors") else d["sensors"]
            for k in keys:
                if node[k] == ref[k]:
                    del node[k]
        Path(path).write_text(yaml.safe_dump({"flexmanip_sim": d}, sort_keys=False), encoding="utf-8")

    @classmethod
    def load(cls, path: str | Path) -> SimSettings:
        """Read a YAML written by :meth:`save`."""
        doc: dict[str, Any] = yaml.safe_load(Path(path).read_text(encoding="utf-8")) or {}
        return cls.from_dict(doc.get("flexmanip_sim", doc))


_NEW_SIM_KEYS = ("settle_damping", "force_scale", "torque_scale")
_NEW_SENSOR_KEYS = ("occlusion_both", "twist_method", "twist_lowpass_hz", "twist_lowpass_order", "markers",
                    "tracking_losses")


def preset(scenario: str, **overrides: Any) -> SimSettings:
    """The settings of a named scenario (sensor noise / occlusion / twist frame), then ``overrides``."""
    s = SimSettings(scenario=scenario)
    if scenario == "occluded_noisy":
        s.sensors.noise_scale = 3.0
        s.sensors.occlusion = True
        s.twist_frame = "world"
        s.storage = "sqlite3"
        s.duration = 20.5
        # sqlite3 costs ~125 B per message: 120 Hz mocap and thinned truth keep the bag < 10 MB
        s.sensors.mocap_rate = 120.0
        s.truth_input_stride = 10
        s.truth_mocap_stride = 4
    for k, v in overrides.items():
        if v is not None:
            setattr(s, k, v)
    return s.check()

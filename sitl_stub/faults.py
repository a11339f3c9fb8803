"""Scheduled fault injection: parse, schedule on sim time, and say what is active now.

Syntax of one fault (CLI `--fault`, repeatable)::

    KIND[.TARGET]@START[:DURATION][=VALUE[,VALUE,VALUE]]

START and DURATION are simulation seconds; without DURATION the fault stays on to the end.
KIND, its VALUE and TARGET:

=============  ==========================================  =====================  =========
kind           value                                       target                 default
=============  ==========================================  =====================  =========
gps_loss       (none)                                      -                      -
gps_glitch     jump [m]: north, or north,east,down         -                      10 north
gps_eph        reported eph = h_acc [m], fixes that bad    -                      5
gps_fix        GPS_RAW_INT fix_type reported (0..6)        -                      2
mag_dist       added field [gauss]: x, or x,y,z (body FRD) -                      0.3 x
imu_drop       (none): no HIGHRES_IMU, IMU unhealthy        -                      -
imu_nan        (none): NaN in HIGHRES_IMU xacc             -                      -
acc_bias       bias step [m/s^2]: x, or x,y,z (body FRD)   -                      0.5 x
packet_loss    loss [%] (both directions)                  companion | gcs | both 100 both
latency        added outgoing delay [ms]                   companion | gcs | both 100 both
jitter         extra delay uniform in 0..VALUE [ms]        companion | gcs | both 20 both
wind_gust      air velocity [m/s]: north, or n,e,d (NED)   -                      5 north
rotor_loss     loss of thrust [%]                          rotor 1..4 (PX4 order) 30 rotor 1
battery_sag    loss of thrust [%] of every rotor, reached  -                      15
               linearly over DURATION, then kept
=============  ==========================================  =====================  =========

A degraded GPS (gps_eph) reports eph = h_acc = VALUE m (HDOP and v_acc scaled alike) and its
fixes carry an extra white error of that size (horizontal rms VALUE, vertical std v_acc); a
fix-type drop (gps_fix) only changes GPS_RAW_INT's fix_type (the fixes keep their position and
rate, as a receiver in 2D or with no fix may), and below 3 the estimator stops fusing the GPS
(the estimate dead-reckons, LOCAL_POSITION_NED turns invalid after EKF2_NOAID_TOUT).
A gust with a DURATION has the (1 - cos) shape (peak at mid-gust); without one it is a step.
A battery sag is a voltage sag: the thrust per unit command of all four rotors falls
linearly from 100 % at START to (100 - VALUE) % at START + DURATION and stays there (the
battery does not recover); without a DURATION it is a step. The collective thrust that
hovers rises to hover / (1 - VALUE/100); neither the rate loop nor MPC_THR_HOVER know.
PX4 quad-X motor order: 1 front-right, 2 back-left, 3 front-left, 4 back-right.

Examples: ``gps_loss@10:2`` (GPS lost at t = 10 s for 2 s), ``gps_glitch@5:3=20,0,0``,
``gps_eph@10:5=5`` (eph 5 m for 5 s), ``gps_fix@10:5=2`` (a 2D fix for 5 s),
``packet_loss.gcs@2:5=50``, ``rotor_loss.2@8=25`` (rotor 2 at 75 % from t = 8 s on),
``battery_sag@0:60=15`` (thrust per unit command 15 % lower after the first minute).

The same effects can be switched on at run time through the SIM_FLT_* parameters
(see params.py); both sources add up (battery sags multiply). Pure: the caller asks `active(t)` each step.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, List, Optional, Sequence, Tuple

Vec3 = Tuple[float, float, float]

LINKS = ("companion", "gcs")

# kind -> (default value vector, value is a vector?, allowed targets or None, default target)
_KINDS: Dict[str, Tuple[Tuple[float, ...], bool, Optional[Tuple[str, ...]], Optional[str]]] = {
    "gps_loss": ((), False, None, None),
    "gps_glitch": ((10.0, 0.0, 0.0), True, None, None),
    "gps_eph": ((5.0,), False, None, None),
    "gps_fix": ((2.0,), False, None, None),
    "mag_dist": ((0.3, 0.0, 0.0), True, None, None),
    "imu_drop": ((), False, None, None),
    "imu_nan": ((), False, None, None),
    "acc_bias": ((0.5, 0.0, 0.0), True, None, None),
    "packet_loss": ((100.0,), False, ("companion", "gcs", "both"), "both"),
    "latency": ((100.0,), False, ("companion", "gcs", "both"), "both"),
    "jitter": ((20.0,), False, ("companion", "gcs", "both"), "both"),
    "wind_gust": ((5.0, 0.0, 0.0), True, None, None),
    "rotor_loss": ((30.0,), False, ("1", "2", "3", "4"), "1"),
    "battery_sag": ((15.0,), False, None, None),
}

KINDS = tuple(_KINDS)


class FaultSyntaxError(ValueError):
    """A --fault string that does not follow KIND[.TARGET]@START[:DURATION][=VALUE]."""


@dataclass(frozen=True)
class Fault:
    kind: str
    start: float
    duration: Optional[float] = None  # None: until the end of the run
    value: Tuple[float, ...] = ()
    target: Optional[str] = None

    def active(self, t: float) -> bool:
        if t < self.start:
            return False
        return self.duration is None or t < self.start + self.duration

    def progress(self, t: float) -> float:
        """0 before START, rising linearly to 1 at START + DURATION and 1 after (a ramp that
        is kept: battery_sag); a fault without a DURATION is a step to 1 at START."""
        if t < self.start:
            return 0.0
        if self.duration is None:
            return 1.0
        return min(1.0, (t - self.start) / self.duration)

    def vec3(self) -> Vec3:
        v = tuple(self.value) + (0.0, 0.0, 0.0)
        return (float(v[0]), float(v[1]), float(v[2]))


def parse_fault(text: str) -> Fault:
    """Parse one fault string (see the module docstring)."""
    s = text.strip()
    if "@" not in s:
        raise FaultSyntaxError(f"{text!r}: missing '@START' (KIND[.TARGET]@START[:DURATION][=VALUE])")
    head, rest = s.split("@", 1)
    kind, _, target = head.partition(".")
    kind = kind.strip().lower()
    if kind not in _KINDS:
        raise FaultSyntaxError(f"{text!r}: unknown fault kind {kind!r}; known: {', '.join(KINDS)}")
    default, is_vec, targets, default_target = _KINDS[kind]
    target = target.strip().lower() or default_target
    if targets is None and target:
        raise FaultSyntaxError(f"{text!r}: fault {kind} takes no target")
    if targets is not None and target not in targets:
        raise FaultSyntaxError(f"{text!r}: target of {kind} must be one of {', '.join(targets)}")
    timing, _, value_s = rest.partition("=")
    start_s, _, dur_s = timing.partition(":")
    try:
        start = float(start_s)
        duration = float(dur_s) if dur_s.strip() else None
    except ValueError as e:
        raise FaultSyntaxError(f"{text!r}: START and DURATION must be numbers of seconds") from e
    if start < 0 or (duration is not None and duration <= 0):
        raise FaultSyntaxError(f"{text!r}: START must be >= 0 and DURATION > 0")
    if value_s.strip():
        if not default:
            raise FaultSyntaxError(f"{text!r}: fault {kind} takes no value")
        try:
            value = tuple(float(x) for x in value_s.split(","))
        except ValueError as e:
            raise FaultSyntaxError(f"{text!r}: VALUE must be numbers separated by commas") from e
        if is_vec and len(value) not in (1, 3):
            raise FaultSyntaxError(f"{text!r}: VALUE of {kind} is one number or three (x,y,z)")
        if not is_vec and len(value) != 1:
            raise FaultSyntaxError(f"{text!r}: VALUE of {kind} is one number")
    else:
        value = default
    if kind == "gps_eph" and not value[0] > 0.0:
        raise FaultSyntaxError(f"{text!r}: VALUE of gps_eph is an accuracy in m, > 0")
    if kind == "gps_fix" and (value[0] != int(value[0]) or not 0 <= value[0] <= 6):
        raise FaultSyntaxError(f"{text!r}: VALUE of gps_fix is a GPS_FIX_TYPE 0..6")
    if kind == "battery_sag" and not 0.0 <= value[0] < 100.0:
        raise FaultSyntaxError(f"{text!r}: VALUE of battery_sag is a loss of thrust in [0, 100) %")
    return Fault(kind=kind, start=start, duration=duration, value=value, target=target)


@dataclass
class ActiveFaults:
    """Everything in effect at one instant; all-zero / False when healthy."""

    gps_lost: bool = False
    gps_offset: Vec3 = (0.0, 0.0, 0.0)
    gps_eph: float = 0.0          # m, degraded accuracy (0: healthy)
    gps_fix: Optional[int] = None  # reported fix type (None: the receiver's own)
    mag_offset: Vec3 = (0.0, 0.0, 0.0)
    imu_dropped: bool = False
    imu_nan: bool = False
    acc_bias: Vec3 = (0.0, 0.0, 0.0)
    loss_pct: Dict[str, float] = field(default_factory=lambda: {"companion": 0.0, "gcs": 0.0})
    latency_s: Dict[str, float] = field(default_factory=lambda: {"companion": 0.0, "gcs": 0.0})
    jitter_s: Dict[str, float] = field(default_factory=lambda: {"companion": 0.0, "gcs": 0.0})
    gust: Vec3 = (0.0, 0.0, 0.0)
    rotor_loss_pct: Dict[int, float] = field(default_factory=dict)  # rotor index 0.. -> %
    thrust_gain: float = 1.0      # battery sag: every rotor's thrust per unit command x this

    def names(self) -> List[str]:
        """Short labels of what is active, for STATUSTEXT and logs."""
        out = []
        if self.gps_lost:
            out.append("gps_loss")
        if any(self.gps_offset):
            out.append("gps_glitch")
        if self.gps_eph > 0.0:
            out.append("gps_eph")
        if self.gps_fix is not None:
            out.append("gps_fix")
        if any(self.mag_offset):
            out.append("mag_dist")
        if self.imu_dropped:
            out.append("imu_drop")
        if self.imu_nan:
            out.append("imu_nan")
        if any(self.acc_bias):
            out.append("acc_bias")
        if any(self.loss_pct.values()):
            out.append("packet_loss")
        if any(self.latency_s.values()):
            out.append("latency")
        if any(self.jitter_s.values()):
            out.append("jitter")
        if any(self.gust):
            out.append("wind_gust")
        if any(self.rotor_loss_pct.values()):
            out.append("rotor_loss")
        if self.thrust_gain < 1.0:
            out.append("battery_sag")
        return out


def _add(a: Vec3, b: Vec3) -> Vec3:
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


def _links(target: Optional[str]) -> Sequence[str]:
    return LINKS if target in (None, "both") else (target,)


class FaultSchedule:
    """The CLI faults plus the SIM_FLT_* parameters; `active(t)` combines them."""

    def __init__(self, faults: Sequence[Fault] = (), params=None):
        self.faults: List[Fault] = list(faults)
        self.params = params  # a ParamStore or None

    @classmethod
    def from_strings(cls, texts: Sequence[str], params=None) -> "FaultSchedule":
        return cls([parse_fault(t) for t in texts], params)

    def active(self, t: float) -> ActiveFaults:
        a = ActiveFaults()
        for f in self.faults:
            if f.kind == "battery_sag":        # a ramp that is kept after its DURATION
                a.thrust_gain *= 1.0 - f.value[0] / 100.0 * f.progress(t)
                continue
            if not f.active(t):
                continue
            k = f.kind
            if k == "gps_loss":
                a.gps_lost = True
            elif k == "gps_glitch":
                a.gps_offset = _add(a.gps_offset, f.vec3())
            elif k == "gps_eph":
                a.gps_eph = max(a.gps_eph, f.value[0])
            elif k == "gps_fix":
                a.gps_fix = int(f.value[0]) if a.gps_fix is None else min(a.gps_fix, int(f.value[0]))
            elif k == "mag_dist":
                a.mag_offset = _add(a.mag_offset, f.vec3())
            elif k == "imu_drop":
                a.imu_dropped = True
            elif k == "imu_nan":
                a.imu_nan = True
            elif k == "acc_bias":
                a.acc_bias = _add(a.acc_bias, f.vec3())
            elif k == "packet_loss":
                for ln in _links(f.target):
                    a.loss_pct[ln] = min(100.0, a.loss_pct[ln] + f.value[0])
            elif k == "latency":
                for ln in _links(f.target):
                    a.latency_s[ln] += f.value[0] / 1000.0
            elif k == "jitter":
                for ln in _links(f.target):
                    a.jitter_s[ln] += f.value[0] / 1000.0
            elif k == "wind_gust":
                a.gust = _add(a.gust, f.vec3())
            elif k == "rotor_loss":
                i = int(f.target or "1") - 1
                a.rotor_loss_pct[i] = min(100.0, a.rotor_loss_pct.get(i, 0.0) + f.value[0])
        p = self.params
        if p is not None and "SIM_FLT_GPS_LOSS" in p:
            if p["SIM_FLT_GPS_LOSS"]:
                a.gps_lost = True
            if p["SIM_FLT_GPS_JUMP"]:
                a.gps_offset = _add(a.gps_offset, (p["SIM_FLT_GPS_JUMP"], 0.0, 0.0))
            if p["SIM_FLT_MAG_DIST"]:
                a.mag_offset = _add(a.mag_offset, (p["SIM_FLT_MAG_DIST"], 0.0, 0.0))
            if p["SIM_FLT_IMU_DROP"]:
                a.imu_dropped = True
            if p["SIM_FLT_ACC_BIAS"]:
                a.acc_bias = _add(a.acc_bias, (p["SIM_FLT_ACC_BIAS"], 0.0, 0.0))
            if p["SIM_FLT_LOSS_PCT"]:
                for ln in LINKS:
                    a.loss_pct[ln] = min(100.0, a.loss_pct[ln] + p["SIM_FLT_LOSS_PCT"])
            if p["SIM_FLT_LAT_MS"]:
                for ln in LINKS:
                    a.latency_s[ln] += p["SIM_FLT_LAT_MS"] / 1000.0
            if p["SIM_FLT_GUST"]:
                a.gust = _add(a.gust, (p["SIM_FLT_GUST"], 0.0, 0.0))
            if p["SIM_FLT_ROTOR"]:
                a.rotor_loss_pct[0] = min(100.0, a.rotor_loss_pct.get(0, 0.0) + p["SIM_FLT_ROTOR"])
            if p["SIM_FLT_SAG"]:
                a.thrust_gain *= 1.0 - p["SIM_FLT_SAG"] / 100.0
            if p.get("SIM_FLT_GPS_EPH", 0.0) > 0.0:
                a.gps_eph = max(a.gps_eph, p["SIM_FLT_GPS_EPH"])
            if p.get("SIM_FLT_GPS_FIX", -1) >= 0:
                fx = int(p["SIM_FLT_GPS_FIX"])
                a.gps_fix = fx if a.gps_fix is None else min(a.gps_fix, fx)
        return a

    def quiet(self) -> bool:
        """True when nothing is scheduled (lets the sim skip per-step work)."""
        return not self.faults


HELP = "START and DURATION" + __doc__.split("START and DURATION", 1)[1].split("The same effects", 1)[0]

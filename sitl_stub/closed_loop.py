"""Closed loop without a network: any controller of the contract shape flying the plant.

``simulate(controller, scenario, seed) -> Trajectory``.  Used by the tests, by
``vtol_offboard.certify`` and by the bench campaigns, so they all fly the same vehicle
(``sitl_stub.plant.Plant``) with the same sensors (``sitl_stub.sensors.SensorSuite``).

Timing (all simulated, no wall clock):
* the plant steps at ``scenario.plant_rate`` (1 kHz default);
* every ``plant_rate / imu_rate`` plant steps (250 Hz default) the IMU is sampled and the
  controller is called with dt = the actual sample interval, the (p, v) of the sensors'
  position estimate (LOCAL_POSITION_NED-like: smoothed, delayed GPS) or the truth
  (``position_source="truth"``), b1 = magnetometer, b2 = accelerometer;
* the command is applied at once and held until the next sample (zero-order hold), as the
  flight stack holds the last SET_ATTITUDE_TARGET: u_t -> normalised thrust by
  ``vtol_offboard.thrust.ThrustModel(hover_thrust=vehicle.hover_thrust)`` (the plant's true
  map) and the body rates to ``plant.set_command``.  A controller that maps its thrust itself
  (``vtol_offboard.control_step.StepController``: the product's per-sample path with its
  learned thrust map) returns ``normalised_thrust``, which is sent as it is.

Command limits (``Scenario.rate_limit``): PX4 and ArduPilot pass offboard/guided body-rate
setpoints to the rate controller without clipping them (PX4's MC_*RATE_MAX applies to its own
attitude controller, ArduPilot's ATC_RATE_*_MAX defaults to 0 = off), so the default is no
limit in the flight stack; but the daemon clips each commanded axis at
``limits.max_body_rate`` = 6 rad/s by default, and the harness models the product, so
``rate_limit`` defaults to 6 rad/s too (None: no clip at all).
The thrust is clipped to 0..1 by the thrust map (reported as saturation).

A controller raising ``ValueError`` (e.g. ``InvalidMeasurement``) on a sample keeps the
previous command (counted in ``Trajectory.rejected``).  Baselines get the extra keywords
``gyro`` and ``quat_true`` when their ``update`` accepts them.

Scenarios start in the air, high above the ground (z = -100 m NED by default); a flight that
falls that far anyway ends at the ground contact (``ground_hit``: a crash, never converged).
"""
from __future__ import annotations

import inspect
import math
from dataclasses import dataclass, replace

import numpy as np

from vtol_offboard.thrust import ThrustModel

from .plant import IRIS, Plant, PlantState, VehicleParams

DEFAULT_ALTITUDE = -100.0  # m NED: start and hold point, far from the ground at z = 0


@dataclass(frozen=True)
class Scenario:
    """One closed-loop flight: vehicle start, reference, environment and sensors.

    p0, v0: initial position/velocity, NED m, m/s; quat0: initial attitude [w, x, y, z]
    body->NED (any, upside down included); omega0: initial body rate FRD rad/s.
    p_ref: the constant reference (NED m); ref_steps: optional ((t, p_ref), ...) switching the
    reference at time t [s].  duration [s].  imu_rate, plant_rate [Hz].
    noise_scale: multiplies every sensor noise density (0 = noise off, 1 = nominal).
    wind: a ``sitl_stub.wind.WindModel`` (or anything with ``velocity(t)``), or None.
    gps_rate [Hz], gps_delay [s]: override the sensors' defaults when not None.
    mag_disturbance: constant magnetometer offset, body FRD, gauss (e.g. a nearby current).
    r1: Earth field NED [gauss] used both by the simulated magnetometer and (by default) the
    controller; r1_controller: the field the controller believes in, if different.
    position_source: "estimate" (sensors' LOCAL_POSITION_NED), "truth", or "gps": the raw GPS
    fixes and the barometer through the daemon's own ``vtol_offboard.gps_position`` source
    (``gps``: its ``GpsConfig``, None = defaults; started in the air about HOME with the true
    initial state, then fed each fix, each IMU sample and the law's last q_d).
    rate_limit: per-axis body-rate command limit [rad/s] or None (see the module docstring).
    v_hat_init: "measured": a controller with ``reset(v_hat0)`` (the observer-free law) starts
    its adaptive state v_hat at the first measured velocity, as a daemon engaging in flight
    would (v_tilde(0) = 0); "zero": the controller's own default (v_hat = 0), which with a
    moving start makes beta (35) command hundreds of rad/s on the first samples.
    """

    name: str = "hover"
    p0: tuple = (0.0, 0.0, DEFAULT_ALTITUDE)
    v0: tuple = (0.0, 0.0, 0.0)
    quat0: tuple = (1.0, 0.0, 0.0, 0.0)
    omega0: tuple = (0.0, 0.0, 0.0)
    p_ref: tuple = (0.0, 0.0, DEFAULT_ALTITUDE)
    ref_steps: tuple = ()
    duration: float = 15.0
    imu_rate: float = 250.0
    plant_rate: float = 1000.0
    noise_scale: float = 1.0
    wind: object = None
    gps_rate: float | None = None
    gps_delay: float | None = None
    mag_disturbance: tuple = (0.0, 0.0, 0.0)
    r1: tuple = (0.2, 0.0, 0.45)
    r1_controller: tuple | None = None
    position_source: str = "estimate"
    gps: object = None
    rate_limit: float | None = 6.0
    v_hat_init: str = "measured"
    vehicle: VehicleParams = IRIS

    def reference_at(self, t: float) -> tuple:
        ref = self.p_ref
        for t_s, p_s in self.ref_steps:
            if t >= t_s:
                ref = p_s
        return tuple(float(c) for c in ref)


@dataclass
class Trajectory:
    """A flown scenario, sampled at the controller rate (arrays of shape (n,) or (n, k)).

    t [s]; p, v, p_ref NED [m, m/s]; quat [w, x, y, z] body->NED (truth); u_t [m/s^2] and
    omega [rad/s FRD] as commanded; thrust (normalised, as sent); att_err [deg]: the
    controller's attitude estimate vs the truth (NaN when it has none: the observer-free law);
    rejected: samples the controller refused; ground_hit: touched the ground.
    """

    scenario: Scenario
    seed: int
    t: np.ndarray
    p: np.ndarray
    v: np.ndarray
    quat: np.ndarray
    p_ref: np.ndarray
    u_t: np.ndarray
    omega: np.ndarray
    thrust: np.ndarray
    att_err: np.ndarray
    rejected: int = 0
    p_seen: np.ndarray | None = None   # the position the controller was given (estimate or truth)
    ground_hit: bool = False
    diverged: bool = False

    # ---- metrics ------------------------------------------------------------------------
    @property
    def error(self) -> np.ndarray:
        """|p - p_ref| [m] per sample."""
        return np.linalg.norm(self.p - self.p_ref, axis=1)

    def final_error(self) -> float:
        return float(self.error[-1])

    def converged(self, tol: float = 0.1, window: float = 2.0, statistic: str = "mean") -> bool:
        """Within ``tol`` [m] of the reference over the last ``window`` seconds, finite, no
        divergence or ground contact.  ``statistic="mean"`` (default) judges the mean true
        error over the window: with the sensors' LOCAL_POSITION_NED-like estimate (GPS-following,
        1 s smoothing) even a perfect hover wanders about 0.07 m mean, 0.15 m peak, from the
        reference, so the peak would judge the GPS, not the law; ``"max"`` judges the peak
        (use it with ``position_source="truth"``)."""
        if self.diverged or self.ground_hit:
            return False
        e = self.error
        if not np.all(np.isfinite(e)):
            return False
        dt = (self.t[-1] - self.t[0]) / (len(self.t) - 1) if len(self.t) > 1 else 0.0
        last = e[self.t > self.t[-1] - window + 0.5 * dt]  # round(window / dt) samples
        value = np.mean(last) if statistic == "mean" else np.max(last)
        return bool(value < tol)

    def _since_last_step(self) -> float:
        steps = [t for t, _ in self.scenario.ref_steps if t <= self.t[-1]]
        return max(steps) if steps else float(self.t[0])

    def settling_time(self, tol: float = 0.1) -> float:
        """Time [s] after the last reference change until the error stays below ``tol``;
        inf if it never does."""
        t0 = self._since_last_step()
        e = self.error
        sel = self.t >= t0
        t, e = self.t[sel], e[sel]
        outside = np.nonzero(~(e < tol))[0]
        if len(outside) == 0:
            return 0.0
        k = outside[-1]
        if k == len(e) - 1:
            return math.inf
        return float(t[k + 1] - t0)

    def rms_error(self, t_from: float = 0.0) -> float:
        sel = self.t >= t_from
        return float(np.sqrt(np.mean(self.error[sel] ** 2)))

    def max_error(self, t_from: float = 0.0) -> float:
        return float(np.max(self.error[self.t >= t_from]))

    def overshoot(self) -> float:
        """How far [m] the vehicle went past the reference along its initial approach direction
        (after the last reference change); 0 when it never crossed."""
        t0 = self._since_last_step()
        sel = self.t >= t0
        e = (self.p - self.p_ref)[sel]
        n0 = np.linalg.norm(e[0])
        if n0 < 1e-9:
            return float(np.max(np.linalg.norm(e, axis=1)))
        d = -e[0] / n0
        return float(max(0.0, np.max(e @ d)))

    def tilt_deg(self) -> np.ndarray:
        """Tilt [deg] per sample: angle of body z from NED down (180 = upside down)."""
        x, y = self.quat[:, 1], self.quat[:, 2]
        return np.degrees(np.arccos(np.clip(1.0 - 2.0 * (x * x + y * y), -1.0, 1.0)))

    def peak_tilt(self, t_from: float = 0.0) -> float:
        return float(np.max(self.tilt_deg()[self.t >= t_from]))

    def effort(self) -> tuple[float, float]:
        """(integral of u_t^2 [m^2/s^3], integral of |omega|^2 [rad^2/s]) over the flight."""
        dt = np.diff(self.t, append=self.t[-1] + (self.t[-1] - self.t[-2] if len(self.t) > 1 else 0.0))
        return float(np.sum(self.u_t ** 2 * dt)), float(np.sum(np.sum(self.omega ** 2, axis=1) * dt))

    def max_att_err(self) -> float:
        """Largest attitude-estimate error [deg]; NaN when the controller has no estimate."""
        a = self.att_err
        return float(np.nanmax(a)) if np.any(np.isfinite(a)) else math.nan

    def altitude_loss(self) -> float:
        """How far [m] the vehicle sank below both its start and its reference altitude:
        max(0, max_t z(t) - max(z0, z_ref)) with z down (NED).  The bounded mu_d (26) caps
        the thrust at g + kp + kv (28), so a start upside down and moving down costs height:
        an intrinsic cost of the law, reported here rather than hidden."""
        floor = max(float(self.scenario.p0[2]), float(np.max(self.p_ref[:, 2])))
        return float(max(0.0, float(np.max(self.p[:, 2])) - floor))

    def u_t_range(self) -> tuple[float, float]:
        return float(np.min(self.u_t)), float(np.max(self.u_t))

    def summary(self, tol: float = 0.1) -> dict:
        ie_u, ie_w = self.effort()
        return {
            "converged": self.converged(tol), "final_error": self.final_error(),
            "settling_time": self.settling_time(tol), "rms_error": self.rms_error(),
            "max_error": self.max_error(), "overshoot": self.overshoot(),
            "peak_tilt": self.peak_tilt(), "effort_u2": ie_u, "effort_w2": ie_w,
            "max_att_err": self.max_att_err(), "rejected": self.rejected,
            "altitude_loss": self.altitude_loss(),
        }


# ------------------------------------------------------------------------------ sensors
NOISE_FIELDS = ("gyro_noise_density", "gyro_random_walk", "acc_noise_density", "acc_random_walk",
                "mag_noise_density", "mag_random_walk", "baro_alt_noise", "gps_pos_noise_xy",
                "gps_pos_noise_z", "gps_vel_noise", "estimate_pos_noise", "estimate_vel_noise",
                "estimate_wander_vel_std")


def make_sensors(scenario: Scenario, seed: int):
    """The SensorSuite configured for the scenario: every noise density and bias walk times
    ``noise_scale``, GPS rate/delay, magnetometer disturbance, the field r1 and the IMU rate."""
    from .presets import sensor_preset
    from .sensors import SensorSuite

    # the vehicle's sensor preset (SensorParams() for iris / x500; the recorded one for px4-sih,
    # arducopter: sitl_stub/presets.py), every noise times noise_scale
    base = sensor_preset(scenario.vehicle.name)

    def scaled(v):
        k = scenario.noise_scale
        return tuple(c * k for c in v) if isinstance(v, tuple) else v * k

    kw = {name: scaled(getattr(base, name)) for name in NOISE_FIELDS}
    kw["imu_rate_hz"] = float(scenario.imu_rate)
    if scenario.gps_rate is not None:
        kw["gps_rate_hz"] = float(scenario.gps_rate)
    if scenario.gps_delay is not None:
        kw["gps_delay_s"] = float(scenario.gps_delay)
    suite = SensorSuite(params=base.with_(**kw), r1_ned_gauss=tuple(scenario.r1), seed=seed)
    suite.mag_disturbance = tuple(float(c) for c in scenario.mag_disturbance)
    return suite


def _accepts_extras(controller) -> bool:
    try:
        sig = inspect.signature(controller.update)
    except (TypeError, ValueError):
        return False
    return "quat_true" in sig.parameters or any(
        p.kind is inspect.Parameter.VAR_KEYWORD for p in sig.parameters.values())


def simulate(controller, scenario: Scenario, seed: int = 0, *, diverge_limit: float = 1e3,
             sensors=None, stop_when_settled: tuple | None = None) -> Trajectory:
    """Fly ``controller`` through ``scenario``; deterministic for a given seed.

    ``sensors``: an object with ``imu(plant)`` and ``estimate(plant)`` replacing the scenario's
    SensorSuite (tests of the harness itself).
    ``stop_when_settled=(tol, hold)``: end the flight once the mean true error over the last
    ``hold`` [s] (after the last reference change) is below ``tol`` [m]: the criterion of
    ``Trajectory.converged(tol, hold)``, so campaigns save CPU without changing the verdict.
    """
    sc = scenario
    veh = sc.vehicle
    dt_plant = 1.0 / sc.plant_rate
    n_per = max(1, int(round(sc.plant_rate / sc.imu_rate)))
    state = PlantState(p=tuple(sc.p0), v=tuple(sc.v0), quat=tuple(sc.quat0), omega=tuple(sc.omega0))
    plant = Plant(params=veh, state=state, wind=sc.wind, seed=seed, dt=dt_plant)
    if sensors is None:
        sensors = make_sensors(sc, seed)
    thrust_map = ThrustModel(hover_thrust=veh.hover_thrust)
    extras = _accepts_extras(controller)
    lim = sc.rate_limit
    truth = sc.position_source == "truth"
    if sc.position_source not in ("truth", "estimate", "gps"):
        raise ValueError(f"position_source must be 'truth', 'estimate' or 'gps', got {sc.position_source!r}")
    gps_src = _GpsFeed(sc) if sc.position_source == "gps" else None
    q_d = None

    n = int(round(sc.duration * sc.imu_rate))
    T = np.empty(n)
    P = np.empty((n, 3))
    PS = np.empty((n, 3))
    V = np.empty((n, 3))
    Qs = np.empty((n, 4))
    R = np.empty((n, 3))
    U = np.empty(n)
    W = np.empty((n, 3))
    TH = np.empty(n)
    AE = np.full(n, np.nan)
    rejected = 0
    diverged = False
    u_t, omega = thrust_map.acceleration(veh.hover_thrust), (0.0, 0.0, 0.0)  # trimmed hover
    t_prev = None
    own = None
    k = 0
    settle_tol, settle_hold = stop_when_settled if stop_when_settled else (None, None)
    last_step_t = max([t for t, _ in sc.ref_steps], default=0.0)
    w_settle = max(1, int(round(settle_hold * sc.imu_rate))) if settle_tol is not None else 0
    err_sum = [0.0]  # cumulative sum of the true error per sample
    for k in range(n):
        t = plant.t
        imu = sensors.imu(plant)
        if imu is None:
            # a sample the stack did not send (a preset's loss model): the controller does not
            # run, the last command holds, as on the real link
            T[k], P[k], V[k], Qs[k], R[k], U[k], W[k], TH[k] = (t, plant.p, plant.v, plant.quat,
                                                               sc.reference_at(t), u_t, omega, TH[k - 1] if k else 0.0)
            PS[k] = PS[k - 1] if k else plant.p
            plant.step_n(n_per)
            if settle_tol is not None:
                err_sum.append(err_sum[-1] + math.dist(P[k], R[k]))
            if plant.on_ground:
                break
            continue
        if truth:
            p, v = plant.p, plant.v
        elif gps_src is not None:
            p, v = gps_src.sample(plant, sensors, imu, q_d)
        else:
            p, v = sensors.estimate(plant)
        p_ref = sc.reference_at(t)
        dt = (t - t_prev) if t_prev is not None else n_per * dt_plant
        t_prev = t
        q_true = plant.quat
        mag = imu.mag
        if k == 0 and sc.v_hat_init == "measured" and hasattr(controller, "reset"):
            controller.reset(v_hat0=tuple(v))
        try:
            if extras:
                cmd = controller.update(dt, p, v, mag, imu.acc, p_ref, gyro=imu.gyro, quat_true=q_true)
            else:
                cmd = controller.update(dt, p, v, mag, imu.acc, p_ref)
            u_t = float(cmd.thrust)
            omega = tuple(float(c) for c in cmd.body_rate)
            own = getattr(cmd, "normalised_thrust", None)
            law = getattr(cmd, "cmd", cmd)
            q_d = getattr(law, "q_d", None)
            q_est = getattr(cmd, "q_used", None)
            if q_est is not None:
                d = abs(sum(a * b for a, b in zip(q_est, q_true)))
                AE[k] = math.degrees(2.0 * math.acos(min(1.0, d)))
        except ValueError:
            rejected += 1
        if lim is not None:
            omega = tuple(max(-lim, min(lim, c)) for c in omega)
        thrust = own if own is not None else thrust_map.normalised(u_t)[0]
        plant.set_command(omega, thrust)
        T[k] = t
        P[k] = plant.p
        PS[k] = p
        V[k] = plant.v
        Qs[k] = q_true
        R[k] = p_ref
        U[k] = u_t
        W[k] = omega
        TH[k] = thrust
        plant.step_n(n_per)
        pp = plant.p
        err = math.dist(pp, p_ref)
        if not all(math.isfinite(c) for c in pp) or err > diverge_limit:
            diverged = True
            break
        if plant.on_ground:  # a crash: the flight is over (ground_hit)
            break
        if settle_tol is not None:
            err_sum.append(err_sum[-1] + math.dist(P[k], p_ref))  # the recorded sample's error
            j = k + 1 - w_settle
            if j >= 0 and T[j] >= last_step_t and (err_sum[k + 1] - err_sum[j]) / w_settle < settle_tol:
                break
    m = k + 1
    return Trajectory(sc, seed, T[:m], P[:m], V[:m], Qs[:m], R[:m], U[:m], W[:m], TH[:m], AE[:m], p_seen=PS[:m],
                      rejected=rejected, ground_hit=plant.on_ground, diverged=diverged)


class _GpsFeed:
    """The daemon's raw-GPS source (``vtol_offboard.gps_position``) fed from the SensorSuite the
    way the service feeds it from GPS_RAW_INT and HIGHRES_IMU: fixes on arrival with their
    stamp, the barometer from ``abs_pressure``, the accelerometer and the law's last q_d."""

    def __init__(self, sc: "Scenario"):
        from vtol_offboard.gps_position import GpsBaroPosition, GpsConfig

        self.src = GpsBaroPosition(sc.gps or GpsConfig())
        self.sc = sc
        self.started = False

    def sample(self, plant, sensors, imu, q_d):
        from vtol_offboard.gps_position import GpsFix, pressure_altitude, pressure_hpa

        t = imu.time_usec * 1e-6
        baro = pressure_altitude(pressure_hpa(imu.abs_pressure)) if imu.abs_pressure > 0 else None
        src = self.src
        if not self.started:
            self.started = True
            src.set_origin(HOME, t, plant.p, plant.v, baro if baro is not None else 0.0)
        src.on_imu(t, imu.acc, baro if imu.fields_updated & 0x200 else None, q_d)
        fx = sensors.gps(plant)
        if fx is not None:
            lat, lon, alt = fx.geodetic(*HOME)
            src.on_fix(GpsFix(t, fx.fix_type, lat, lon, alt, (fx.v[0], fx.v[1]), fx.satellites_visible,
                              fx.eph, fx.hdop, fx.time_usec * 1e-6))
        s = src.sample(t)
        return s.p, s.v


HOME = (47.397742, 8.545594, 488.0)   # the NED origin of the campaigns' raw GPS (sitl_stub's default home)


# --------------------------------------------------------------------- random initial states
def random_quat(rng: np.random.Generator) -> tuple:
    """Uniformly distributed attitude on SO(3) (normalised Gaussian 4-vector), w >= 0."""
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    if q[0] < 0:
        q = -q
    return tuple(float(c) for c in q)


def random_ball(rng: np.random.Generator, radius: float) -> tuple:
    """Uniform in the ball of the given radius."""
    d = rng.normal(size=3)
    d /= np.linalg.norm(d)
    r = radius * rng.random() ** (1.0 / 3.0)
    return tuple(float(c) for c in d * r)


def random_scenario(seed: int, *, max_pos_error: float = 10.0, max_speed: float = 3.0,
                    max_rate: float = 0.0, base: Scenario | None = None, name: str = "random") -> Scenario:
    """A seeded random initial condition: uniform attitude (upside down included), position
    error uniform in a ball of ``max_pos_error`` [m], velocity in a ball of ``max_speed``
    [m/s], body rate in a ball of ``max_rate`` [rad/s]; the reference is ``base.p_ref``."""
    base = base or Scenario()
    rng = np.random.default_rng([seed, 0x5EED])
    q = random_quat(rng)
    e = random_ball(rng, max_pos_error)
    v = random_ball(rng, max_speed)
    w = random_ball(rng, max_rate) if max_rate > 0 else (0.0, 0.0, 0.0)
    p0 = tuple(base.p_ref[i] + e[i] for i in range(3))
    return replace(base, name=f"{name}-{seed}", p0=p0, v0=v, quat0=q, omega0=w)

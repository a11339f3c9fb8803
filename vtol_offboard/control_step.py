"""One control step per fresh HIGHRES_IMU sample: a pure function of the sample and the step's state.

The daemon (service.py) decodes the message, checks it is from the autopilot and finite, and
hands over what it says; ``ControlStep.sample`` returns what to send and what to record.  The
step owns everything that lives at the IMU rate:

- the IMU sample clock: dt from time_usec (never a wall clock), repeats, gaps, reboots;
- the latest magnetometer direction (only fresh fields replace it: PX4 refreshes it in ~6 % of
  HIGHRES_IMU samples, ArduPilot scales it x1000; only its direction is used);
- the controller (``controller.ObserverFreeController``: the law, its feedforward and integral);
- the thrust map learned in flight (``thrust_estimator.HoverThrustEstimator``) or a fixed one;
- the lift-off ramp (``takeoff.LiftoffRamp``) in the sequencer's "liftoff" phase;
- the body-rate clip and the saturation flags.
No clock, no I/O, no logging: deterministic given the samples, so tests drive it directly.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from .controller import ControlCommand, InvalidMeasurement, ObserverFreeController
from .disturbance import DisturbanceConfig, DisturbanceEstimator
from .safety import finite_command
from .takeoff import LiftoffRamp, LiftoffState, TakeoffConfig
from .thrust import ThrustModel, curve
from .thrust_estimator import HoverThrustEstimator, ThrustEstimatorConfig
from .velocity import ComplementaryVelocity, VelocityBlendConfig

ZERO3 = (0.0, 0.0, 0.0)
MAX_STEP_DT = 0.1          # s: a longer IMU gap is not integrated over (the law restarts its dt)
REBOOT_BACKSTEP_US = 1_000_000
THRUST_LEARN_MAX_SPEED = 1.5   # m/s horizontal: the thrust map learns only below it (sample())
CANNOT_HOLD_S = 1.0            # s of a hold's feedforward cut by the tilt limit before it is said


@dataclass(frozen=True)
class ImuReading:
    """What one HIGHRES_IMU says: time_usec, the accelerometer (FRD, m/s^2), the magnetometer
    (FRD, any unit) or None when its fields are not fresh in this message."""

    time_usec: int
    acc: tuple
    mag: tuple | None = None


@dataclass(frozen=True)
class Reference:
    """The reference the law tracks at this sample: p, v, a, j (NED; v = a = j = 0: constant)
    and the heading chi [rad, 0 north, pi/2 east] with its rate chi_dot [rad/s] (heading.py)."""

    p: tuple
    v: tuple = ZERO3
    a: tuple = ZERO3
    j: tuple = ZERO3
    chi: float = 0.0
    chi_dot: float = 0.0


@dataclass
class StepResult:
    """What ``sample`` decided.

    kind: "repeat" (time_usec not newer: skipped), "reboot" (went back by more than 1 s),
          "first" (the first sample: no dt yet), "gap" (dt > MAX_STEP_DT: not integrated),
          "none" (send nothing), "idle" (zero rates and thrust), "liftoff" (the ramp),
          "control" (the law), "rejected" (the law refused the sample), "nonfinite_command".
    send: a SET_ATTITUDE_TARGET (rates, thrust) should go out now.
    """

    kind: str
    dt: float = 0.0
    send: bool = False
    rates: tuple = ZERO3
    thrust: float = 0.0
    cmd: ControlCommand | None = None
    ref: Reference | None = None
    u_t: float = math.nan
    sat_thrust: bool = False
    sat_rate: bool = False
    integrated: bool = False       # the law's integral advanced on this step
    a_delta: tuple = ZERO3         # the disturbance feedforward (D4) added to the reference's a
    error: str = ""
    notes: list = field(default_factory=list)   # (severity, text) for the console / GCS


class ControlStep:
    """Feed ``sample`` with every HIGHRES_IMU that carries a fresh accelerometer."""

    def __init__(self, gains, thrust_prior: ThrustModel, *, max_body_rate: float = 6.0,
                 learn_thrust: bool = True, estimator_cfg: ThrustEstimatorConfig | None = None,
                 takeoff_cfg: TakeoffConfig | None = None, prior_source: str = "config",
                 a_ref_max: float = 5.0, acc_filter_s: float = 0.0,
                 disturbance_cfg: DisturbanceConfig | None = None, ff_tilt_max_deg: float | None = None):
        self.gains = gains
        self.disturbance = DisturbanceEstimator(disturbance_cfg)
        self.ff_tilt_max_deg = ff_tilt_max_deg
        self._last_mu = None           # mu_d of the last control step: what acted since
        self.cut_s = 0.0               # how long the tilt limit has cut a hold's feedforward
        self._cut_said = False
        self.max_body_rate = float(max_body_rate)
        self.a_ref_max = float(a_ref_max)
        self.acc_filter_s = float(acc_filter_s)
        self._acc_f = None
        self.learn_thrust = bool(learn_thrust)
        self.fixed_map = thrust_prior
        self.estimator = HoverThrustEstimator(thrust_prior, estimator_cfg, prior_source=prior_source)
        self.takeoff_cfg = takeoff_cfg or TakeoffConfig()
        self.ctrl: ObserverFreeController | None = None
        self.ramp: LiftoffRamp | None = None
        self.b1 = None
        self.chi = 0.0                 # the heading reference of the last control step (held in the ramp)
        self.last_us = None
        self.last_thrust = 0.0         # the thrust sent last: what acts until the next sample
        self.last_sat = False
        self.contact_s = 0.0           # how long the ground has been carrying the vehicle (below)
        self._sf_f = None
        self._th_eff = 0.0
        self.steps = 0
        self.saturations = 0
        self.rate_clips = 0
        self._converged_said = False

    # ---------------------------------------------------------------- set-up
    def set_prior(self, prior: ThrustModel, source: str) -> None:
        """A better prior (the autopilot's hover parameter) before the flight starts."""
        self.fixed_map = prior
        self.estimator = HoverThrustEstimator(prior, self.estimator.cfg, prior_source=source)
        self._converged_said = False

    def start_controller(self, r1, v0=ZERO3) -> None:
        """(Re)create the law with r1 (NED, any unit) and v_hat = v0 (a fresh flight)."""
        self.ctrl = ObserverFreeController(self.gains, r1, v_hat0=v0 or ZERO3, a_ref_max=self.a_ref_max,
                                           ff_tilt_max_deg=self.ff_tilt_max_deg)
        self._last_mu = None

    def restart_clock(self) -> None:
        """Forget the sample clock (the autopilot rebooted: its time_usec starts again)."""
        self.last_us = None

    @property
    def thrust_map(self) -> ThrustModel:
        return self.estimator.model() if self.learn_thrust else self.fixed_map

    def _normalised(self, u_t: float) -> tuple[float, bool]:
        return self.estimator.normalised(u_t) if self.learn_thrust else self.fixed_map.normalised(u_t)

    # ---------------------------------------------------------------- the step
    def sample(self, imu: ImuReading, *, mode: str, p=None, v=None, reference=None,
               airborne: bool = False, integrate: bool = False) -> StepResult:
        """One fresh-accelerometer HIGHRES_IMU sample.

        mode: the sequencer's setpoint mode ("none" | "idle" | "liftoff" | "control").
        p, v: the latest position estimate (NED) or None.  reference: callable(dt) -> Reference
        (stepped once per integrated sample, so the reference moves on the IMU clock).
        airborne: the thrust estimator may learn.  integrate: the law's integral may advance.
        """
        tus = int(imu.time_usec)
        prev = self.last_us
        if prev is not None and tus <= prev:
            if prev - tus > REBOOT_BACKSTEP_US:
                self.last_us = tus
                return StepResult("reboot")
            return StepResult("repeat")
        self.last_us = tus
        mag = imu.mag
        if mag is not None and (mag[0] or mag[1] or mag[2]):
            self.b1 = tuple(mag)
        if prev is None:
            return StepResult("first")
        dt = (tus - prev) * 1e-6
        if dt > MAX_STEP_DT:
            self.estimator.freeze()
            return StepResult("gap", dt)
        acc = imu.acc
        if self.acc_filter_s > 0.0:
            # a first-order low-pass on b2 (the stack's accelerometer may be noisier than the law
            # wants: PX4 SIH ~1 m/s^2 per sample); it adds about acc_filter_s of delay
            f = self._acc_f
            if f is None:
                f = acc
            else:
                a = 1.0 - math.exp(-dt / self.acc_filter_s)
                f = (f[0] + (acc[0] - f[0]) * a, f[1] + (acc[1] - f[1]) * a, f[2] + (acc[2] - f[2]) * a)
            self._acc_f = acc = f
        sf_up = -acc[2]
        self._ground_contact(dt, sf_up)
        # the thrust estimator learns from what the last command made the rotors do
        if self.learn_thrust:
            # not while flying fast: the drag's body-z part then enters -b2_z (eq. (12)), at PX4
            # SIH's 1 /s and 5 m/s about 2 m/s^2, and would be learned as thrust.  (A strong wind
            # at a hold does the same through the air speed: 12 m/s on the iris made the map 10 %
            # high; gating on the lean instead kept a wrong prior from being learned in a
            # manoeuvre, test_control_step.py, so that stays a known limit)
            slow = v is None or v[0] * v[0] + v[1] * v[1] < THRUST_LEARN_MAX_SPEED ** 2
            self.estimator.update(dt, self.last_thrust, sf_up, airborne=airborne and mode == "control" and slow,
                                  saturated=self.last_sat)
        res = StepResult(mode, dt)
        if self.learn_thrust and self.estimator.converged and not self._converged_said:
            self._converged_said = True
            est = self.estimator
            res.notes.append((6, f"thrust map learned: hover {est.hover_thrust:.3f} "
                                 f"(prior {est.prior.hover_thrust:.3f} from {est.prior_source})"))
        if mode == "none":
            return res
        if mode == "liftoff" and p is not None and v is not None:
            return self._liftoff(res, dt, p, v, acc)
        self.ramp = None
        if mode != "control" or self.ctrl is None or p is None or self.b1 is None:
            res.kind = "idle"
            res.send = True
            self.last_thrust, self.last_sat = 0.0, False
            self._last_mu = None
            self.disturbance.update(dt, ZERO3, ZERO3, adapt=False)
            return res
        ref = reference(dt) if reference is not None else Reference(tuple(p))
        res.ref = ref
        res.integrated = integrate and not self.last_sat
        # the disturbance learns from what the last mu_d made the vehicle do, only when it was
        # flown as asked (airborne, thrust not saturated, the ground not carrying it)
        dist = self.disturbance
        mu = self._last_mu
        dist.update(dt, v, mu if mu is not None else ZERO3,
                    adapt=mu is not None and airborne and not self.last_sat and self.contact_s == 0.0,
                    v_r=ref.v, a_r=ref.a, e_p=(p[0] - ref.p[0], p[1] - ref.p[1], p[2] - ref.p[2]))
        a_d, j_d = dist.feedforward(ref.v, ref.a)
        a_r, j_r = ref.a, ref.j
        if a_d[0] or a_d[1] or j_d[0] or j_d[1]:
            a_r = (a_r[0] + a_d[0], a_r[1] + a_d[1], a_r[2])
            j_r = (j_r[0] + j_d[0], j_r[1] + j_d[1], j_r[2])
        res.a_delta = a_d
        try:
            chi = getattr(ref, "chi", 0.0)
            cmd = self.ctrl.update(dt, p, v, self.b1, acc, ref.p, ref.v, a_r, j_r,
                                   integrate=res.integrated, chi=chi, chi_dot=getattr(ref, "chi_dot", 0.0))
            self.chi = chi
        except InvalidMeasurement as exc:
            res.kind, res.error = "rejected", str(exc)
            self._last_mu = None
            return res
        self._last_mu = cmd.mu_d
        self._authority(res, dt, a_r, cmd.a_ref, ref.v)
        thrust, sat = self._normalised(cmd.thrust)
        lim = self.max_body_rate
        w = cmd.body_rate
        rates = (min(max(w[0], -lim), lim), min(max(w[1], -lim), lim), min(max(w[2], -lim), lim))
        res.sat_rate = rates != w
        res.sat_thrust = sat
        if not finite_command(rates, thrust):
            res.kind = "nonfinite_command"
            return res
        res.cmd, res.rates, res.thrust, res.u_t, res.send = cmd, rates, thrust, cmd.thrust, True
        self.last_thrust, self.last_sat = thrust, sat
        self.steps += 1
        self.saturations += sat
        self.rate_clips += res.sat_rate
        return res

    def _authority(self, res: StepResult, dt: float, asked, used, v_r) -> None:
        """Say once, after CANNOT_HOLD_S of it, when the feedforward the disturbance needs at a
        hold is cut by the tilt limit (or the norm bound): the vehicle is being pushed off
        and cannot come back, and the operator should hear it before the hold times out."""
        cut = (asked[0] - used[0]) ** 2 + (asked[1] - used[1]) ** 2 > 1e-6
        at_rest = v_r[0] * v_r[0] + v_r[1] * v_r[1] + v_r[2] * v_r[2] < 0.01
        if cut and at_rest:
            self.cut_s += dt
            if self.cut_s >= CANNOT_HOLD_S and not self._cut_said:
                self._cut_said = True
                need, have = math.hypot(asked[0], asked[1]), math.hypot(used[0], used[1])
                lim = f"the tilt limit {self.ff_tilt_max_deg:g} deg" if self.ff_tilt_max_deg else "the feedforward bound"
                res.notes.append((4, f"cannot hold: the push needs {need:.1f} m/s^2 horizontally, "
                                     f"{lim} gives {have:.1f}; drifting downwind"))
        else:
            self.cut_s = 0.0
            if self._cut_said and not cut:
                self._cut_said = False

    def _ground_contact(self, dt, sf_up) -> None:
        """Ground contact seen by the accelerometer, without the attitude or the position: in
        the air -b2_z is the thrust the rotors deliver (k F_e(thrust)); on the ground it reads
        about g whatever the thrust, because the ground carries the rest.  So the specific force
        exceeding the thrust map's prediction, while the thrust is below hover,
        is contact; ``contact_s`` counts how long it has lasted (0 when it stops).  (A tenth of g
        over the prediction: the learned map is good to ~2 %; the sequencer also asks for the
        end of the descent before it believes it.)"""
        est = self.estimator
        self._th_eff += (self.last_thrust - self._th_eff) * (1.0 - math.exp(-dt / est.cfg.rotor_tau_s))
        a = 1.0 - math.exp(-dt / 0.1)
        self._sf_f = sf_up if self._sf_f is None else self._sf_f + (sf_up - self._sf_f) * a
        predicted = est.k * curve(self._th_eff, est.e) if self.learn_thrust else self.fixed_map.acceleration(self._th_eff)
        g = est.g
        if self._sf_f > 0.8 * g and self._sf_f - predicted > 0.1 * g and predicted < 0.9 * g:
            self.contact_s += dt
        else:
            self.contact_s = 0.0

    def _liftoff(self, res: StepResult, dt, p, v, acc) -> StepResult:
        """The ramp sets the thrust; the law steers the attitude (its body rates, the reference
        held where the ramp began, the integral frozen), so a weak rotor that tips the vehicle
        as it gets light is caught before lift-off instead of sliding it along the ground."""
        if self.ramp is None:
            est = self.estimator
            self.ramp = LiftoffRamp(self.takeoff_cfg, est.hover_thrust, est.e)
            self._ramp_p = tuple(p)
        r = self.ramp
        thrust = r.step(dt, p, v, -acc[2], tilt_deg=_tilt_from_accelerometer(acc))
        rates = ZERO3
        if self.ctrl is not None and self.b1 is not None and r.state is not LiftoffState.FAILED:
            try:
                cmd = self.ctrl.update(dt, p, v, self.b1, acc, self._ramp_p, integrate=False, chi=self.chi)
                lim = self.max_body_rate
                w = cmd.body_rate
                rates = (min(max(w[0], -lim), lim), min(max(w[1], -lim), lim), min(max(w[2], -lim), lim))
                if not finite_command(rates, thrust):
                    rates = ZERO3
            except InvalidMeasurement:
                rates = ZERO3
        res.kind, res.send, res.thrust, res.rates = "liftoff", True, thrust, rates
        self.last_thrust, self.last_sat = thrust, False
        self._last_mu = None
        if r.state is LiftoffState.LIFTED and math.isfinite(r.k_seed):
            self.estimator.seed(r.k_seed, rel_std=0.05)
        return res


def _tilt_from_accelerometer(acc) -> float:
    """Tilt [deg] while the vehicle is not accelerating (on the ground, in the ramp): the
    specific force is then -g along the NED down axis, b2 = -R g e3, so cos(tilt) = -b2_z / |b2|."""
    n = math.sqrt(acc[0] * acc[0] + acc[1] * acc[1] + acc[2] * acc[2])
    if n < 1e-6:
        return 0.0
    return math.degrees(math.acos(min(1.0, max(-1.0, -acc[2] / n))))


@dataclass(frozen=True)
class StepCommand:
    """What ``StepController.update`` returns: the contract shape of ``sitl_stub.closed_loop``
    (thrust = u_t in m/s^2, body_rate) plus the normalised thrust the product would send."""

    thrust: float
    body_rate: tuple
    normalised_thrust: float
    cmd: ControlCommand | None


class StepController:
    """``ControlStep`` in the controller contract of ``sitl_stub.closed_loop.simulate``, so the
    campaigns fly the product's own per-sample path (learned thrust map from a prior, integral
    gating, rate clip) and not the bare law with the plant's true thrust map.

    The vehicle is in the air (campaigns start airborne) and the reference is the scenario's
    p_ref, held constant between steps, or a ``reference(dt) -> Reference`` when given.  The
    velocity goes through the daemon's blend (``velocity.ComplementaryVelocity``, default
    configuration; ``velocity_blend=None``: as given), updated when the estimate changes (the
    campaigns hold it between its 50 Hz samples, as the link does).
    """

    def __init__(self, gains, r1, thrust_prior: ThrustModel, *, learn_thrust: bool = True,
                 integrate: bool = True, max_body_rate: float = 6.0, reference=None,
                 velocity_blend: VelocityBlendConfig | None = VelocityBlendConfig(), **kw):
        self.step = ControlStep(gains, thrust_prior, max_body_rate=max_body_rate,
                                learn_thrust=learn_thrust, **kw)
        self.blend = ComplementaryVelocity(velocity_blend) if velocity_blend is not None else None
        self._pv = None
        self._v = None
        self.r1 = r1
        self.integrate = integrate
        self._ref_at_rest = True
        self.reference = reference
        self._us = 0
        self.step.start_controller(r1)

    def reset(self, v_hat0=ZERO3) -> None:
        self.step.start_controller(self.r1, v_hat0)

    def update(self, dt, p, v, b1, b2, p_ref) -> StepCommand:
        if self._us == 0:   # the first sample only starts the clock: give it a predecessor
            self.step.sample(ImuReading(0, tuple(b2), tuple(b1)), mode="none")
        self._us += max(1, int(round(dt * 1e6)))
        if self.blend is not None:
            pv = (tuple(p), tuple(v))
            if pv != self._pv:          # a new estimate sample
                self._pv = pv
                self._v = self.blend.update(self._us * 1e-6, p, v)
            v = self._v
        ref_fn = self.reference or (lambda _dt: Reference(tuple(p_ref)))
        seen = []

        def ref(dt):
            r = ref_fn(dt)
            seen.append(r)
            return r
        # the integral advances with the reference at rest, as the daemon's sequencer gates it
        # (Sequencer.integrating); the gate reads the reference of the previous sample
        at_rest = self._ref_at_rest
        r = self.step.sample(ImuReading(self._us, tuple(b2), tuple(b1)), mode="control", p=p, v=v,
                             reference=ref, airborne=True, integrate=self.integrate and at_rest)
        if seen:
            vr = seen[-1].v
            self._ref_at_rest = vr[0] == 0.0 and vr[1] == 0.0 and vr[2] == 0.0
        if r.kind == "rejected":
            raise InvalidMeasurement(r.error)
        if not r.send:
            raise InvalidMeasurement(f"no command ({r.kind})")
        return StepCommand(r.u_t, r.rates, r.thrust, r.cmd)

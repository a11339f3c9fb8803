"""`python -m sitl_stub`: one simulated quadrotor speaking MAVLink 2 over UDP like PX4 SITL.

With no arguments: PX4 personality, iris at PX4's default home (Zurich), real time,
companion link 127.0.0.1:14580 -> 127.0.0.1:14540 and GCS link 127.0.0.1:18570 -> 127.0.0.1:14550
(PX4 SITL instance 0's ports). Prints one line "sitl_stub ready ..." on stdout once the sockets are
bound (test fixtures wait for it), and a statistics line on stderr at exit (SIGINT/SIGTERM or
--duration).
"""
from __future__ import annotations

import argparse
import signal
import sys

from vtol_offboard.config import load_signing_key as load_key

from .faults import HELP as FAULT_HELP, FaultSyntaxError, parse_fault

EPILOG = """\
ports (PX4 SITL, instance N adds N to each):
  companion: bound to 14580, sends to 14540    GCS: bound to 18570, sends to 14550
  each link answers whoever last sent to its bound port.

lockstep:
  With --lockstep the simulation advances one IMU period (1/--imu-rate s) per
  SET_ATTITUDE_TARGET received on the companion link: a client that answers each
  HIGHRES_IMU with one setpoint flies a reproducible closed loop as fast as both
  processes allow. Before the first setpoint, and after --lockstep-timeout wall seconds
  without one (counted, reported as NAMED_VALUE_INT "LS_TMO" at 1 Hz and at exit),
  the simulation free-runs at --speed.

faults (--fault, repeatable): KIND[.TARGET]@START[:DURATION][=VALUE[,VALUE,VALUE]]
""" + FAULT_HELP + """
  Also at run time through parameters SIM_FLT_GPS_LOSS, SIM_FLT_GPS_JUMP, SIM_FLT_MAG_DIST,
  SIM_FLT_IMU_DROP, SIM_FLT_ACC_BIAS, SIM_FLT_LOSS_PCT, SIM_FLT_LAT_MS, SIM_FLT_GUST, SIM_FLT_ROTOR,
  SIM_FLT_SAG (a steady battery sag [%] while set), SIM_FLT_GPS_EPH (eph [m] while > 0),
  SIM_FLT_GPS_FIX (fix_type while >= 0).

no position estimate (--no-position-estimate, or the parameters at run time; docs/gps.md):
  px4        EKF2_GPS_CTRL = 0: LOCAL_POSITION_NED / GLOBAL_POSITION_INT keep coming with the
             horizontal position held, ESTIMATOR_STATUS flags 229 with NaN horizontal ratios;
             arming in a position mode denied ("Arming denied: Resolve system health failures
             first"), OFFBOARD on attitude/rate setpoints arms.
  ardupilot  EK3_SRC1_POSXY = EK3_SRC1_VELXY = 0: no LOCAL_POSITION_NED (after 15 s of dead
             reckoning when set in flight), GLOBAL_POSITION_INT with the GPS's lat/lon; GUIDED
             arming refused ("Arm: Need Position Estimate"), GUIDED_NOGPS (mode 20) arms and
             takes SET_ATTITUDE_TARGET, LAND works.
  px4 MAV_CMD_INJECT_FAILURE is never acknowledged and changes nothing, as on PX4 SIH.

vehicles (--vehicle):
  iris, x500   idealised: hover 0.5, fresh magnetometer on every sample, no losses, a smooth estimate.
  px4-sih      PX4 SITL with SIH as recorded (sitl_stub/data/real_px4-sih.json): its rate-loop step
               response, linear thrust curve (hover 0.49), IMU noise, magnetometer fresh at 14 Hz,
               11 % of HIGHRES_IMU samples not sent, estimate at 50 Hz with noise and wander.
  arducopter   ArduCopter SITL as recorded (real_arducopter.json): input shaping and attitude hold
               of body-rate commands, measured thrust curve (hover 0.36, MOT_THST_HOVER says 0.39),
               magnetometer flagged fresh always but changing at 10 Hz. Implies --autopilot ardupilot
               unless --autopilot is given.

personalities:
  px4        HEARTBEAT autopilot 12, PX4 custom modes (POSCTL at boot), default streams on.
  ardupilot  HEARTBEAT autopilot 3, ArduCopter modes (STABILIZE at boot), no streams until
             requested, position estimate after --ekf-delay s, arming after --arm-delay s,
             GUID_OPTIONS / GUID_TIMEOUT semantics for SET_ATTITUDE_TARGET.
"""


def _addr(text: str):
    host, _, port = text.rpartition(":")
    return (host or "127.0.0.1", int(port))


def _home(text: str):
    parts = [float(x) for x in text.split(",")]
    if len(parts) != 3:
        raise argparse.ArgumentTypeError("--home is LAT,LON,ALT (deg, deg, m AMSL)")
    return tuple(parts)


def _fault(text: str) -> str:
    try:
        parse_fault(text)
    except FaultSyntaxError as e:
        raise argparse.ArgumentTypeError(str(e))
    return text


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m sitl_stub", description=__doc__.split("\n\n")[0],
                                 epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--autopilot", choices=("px4", "ardupilot"), default=None,
                    help="flight-stack personality (default: px4, or ardupilot with --vehicle arducopter)")
    ap.add_argument("--vehicle", default="iris",
                    help="vehicle preset: iris | x500 (idealised) | px4-sih | arducopter (identified on the real "
                         "stacks, see docs/real_stacks.md) (default iris)")
    ap.add_argument("--home", type=_home, default=None, metavar="LAT,LON,ALT",
                    help="home position, deg, deg, m AMSL (default PX4's 47.397742,8.545594,488)")
    ap.add_argument("--seed", type=int, default=0, help="random seed of sensor noise and wind (default 0)")
    ap.add_argument("--hover-thrust", type=float, default=None,
                    help="normalised thrust that hovers (sets the plant and MPC_THR_HOVER; default: preset, 0.5)")
    ap.add_argument("--imu-rate", type=int, default=250, choices=(50, 100, 125, 200, 250, 500, 1000),
                    help="IMU sample rate = simulation tick [Hz] (default 250; HIGHRES_IMU up to this)")
    ap.add_argument("--speed", type=float, default=1.0, help="real-time factor when free-running (default 1)")
    ap.add_argument("--lockstep", action="store_true", help="advance one IMU period per companion SET_ATTITUDE_TARGET")
    ap.add_argument("--lockstep-timeout", type=float, default=0.2, metavar="S",
                    help="wall seconds without a setpoint before free-running again (default 0.2)")
    ap.add_argument("--duration", type=float, default=None, metavar="S", help="exit after S seconds of simulation time")
    ap.add_argument("-i", "--instance", type=int, default=0, help="PX4 instance number: adds N to every default port")
    ap.add_argument("--bind", default="127.0.0.1", help="local address to bind both links to (default 127.0.0.1)")
    ap.add_argument("--companion-port", type=int, default=None, help="companion link local port (default 14580+N)")
    ap.add_argument("--companion-remote", type=_addr, default=None, metavar="HOST:PORT",
                    help="where the companion link sends until someone talks to it (default 127.0.0.1:14540+N)")
    ap.add_argument("--gcs-port", type=int, default=None, help="GCS link local port (default 18570+N)")
    ap.add_argument("--gcs-remote", type=_addr, default=None, metavar="HOST:PORT",
                    help="where the GCS link sends until someone talks to it (default 127.0.0.1:14550)")
    ap.add_argument("--sysid", type=int, default=1, help="MAVLink system id (default 1)")
    ap.add_argument("--fault", action="append", type=_fault, default=[], metavar="SPEC",
                    help="schedule a fault (repeatable); syntax below")
    ap.add_argument("--wind", type=_home, default=(0.0, 0.0, 0.0), metavar="N,E,D", help="steady wind NED m/s")
    ap.add_argument("--turbulence", type=float, default=0.0, metavar="SIGMA", help="Dryden turbulence sigma m/s")
    ap.add_argument("--noiseless", action="store_true", help="switch every sensor noise off")
    ap.add_argument("--ekf-delay", type=float, default=None, metavar="S",
                    help="ardupilot: s until the EKF origin / LOCAL_POSITION_NED (default 2; real SITL ~20)")
    ap.add_argument("--gps-fix-delay", type=float, default=None, metavar="S",
                    help="ardupilot: s until the GPS 3D fix; before it GLOBAL_POSITION_INT is at lat = lon = 0 and "
                         "the EKF origin and home wait for it (default 0; real SITL ~10)")
    ap.add_argument("--arm-delay", type=float, default=None, metavar="S",
                    help="ardupilot: s until arming checks pass (default 3; real SITL ~41)")
    ap.add_argument("--no-position-estimate", action="store_true",
                    help="the autopilot's estimator has no horizontal aiding from the start: px4 "
                         "EKF2_GPS_CTRL=0, ardupilot EK3_SRC1_POSXY=EK3_SRC1_VELXY=0 (docs/gps.md); "
                         "GPS_RAW_INT and the baro keep coming")
    ap.add_argument("--no-mag-quirk", action="store_true", help="ardupilot: send HIGHRES_IMU magnetometer in gauss")
    ap.add_argument("--param", action="append", default=[], metavar="NAME=VALUE", help="set a parameter at boot (repeatable)")
    ap.add_argument("--signing-key", metavar="FILE", default=None,
                    help="MAVLink 2 signing key file (32 raw bytes or 64 hex characters): sign every message "
                         "and drop unsigned or wrongly signed ones, on both links")
    ap.add_argument("--mission", metavar="FILE", default=None,
                    help="a QGC WPL 110 plan stored at boot, as if uploaded before (PX4 keeps its mission "
                         "across reboots); ardupilot: line 0 is the home")
    ap.add_argument("-v", "--verbose", action="store_true", help="log STATUSTEXTs on stderr")
    return ap




def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    key = None
    if args.signing_key:
        try:
            key = load_key(args.signing_key)
        except (OSError, ValueError) as exc:
            print(f"--signing-key: {exc}", file=sys.stderr)
            return 2
    from .mavlink_io import Server, ServerConfig
    from .sim import DEFAULT_HOME, SimConfig, Simulation

    from .presets import PRESETS, autopilot_of

    if args.vehicle.lower() not in PRESETS:
        print(f"--vehicle: unknown preset {args.vehicle!r}; choose one of {sorted(PRESETS)}", file=sys.stderr)
        return 2
    autopilot = args.autopilot or autopilot_of(args.vehicle)
    n = args.instance
    sim_cfg = SimConfig(autopilot=autopilot, vehicle=args.vehicle.lower(), home=args.home or DEFAULT_HOME,
                        seed=args.seed, imu_rate=args.imu_rate, hover_thrust=args.hover_thrust,
                        faults=list(args.fault), wind=tuple(args.wind), turbulence=args.turbulence,
                        noiseless=args.noiseless, ekf_origin_delay=args.ekf_delay,
                        arm_ready_delay=args.arm_delay, gps_fix_delay=args.gps_fix_delay, mag_quirk=False if args.no_mag_quirk else None,
                        no_position_estimate=args.no_position_estimate)
    sim = Simulation(sim_cfg)
    for kv in args.param:
        name, _, val = kv.partition("=")
        if not sim.params.set(name.strip(), float(val)):
            print(f"unknown parameter {name!r}", file=sys.stderr)
            return 2
    cfg = ServerConfig(bind=args.bind,
                       companion_port=args.companion_port if args.companion_port is not None else 14580 + n,
                       companion_remote=args.companion_remote or ("127.0.0.1", 14540 + n),
                       gcs_port=args.gcs_port if args.gcs_port is not None else 18570 + n,
                       gcs_remote=args.gcs_remote or ("127.0.0.1", 14550),
                       speed=args.speed, lockstep=args.lockstep, lockstep_timeout=args.lockstep_timeout,
                       duration=args.duration, sysid=args.sysid, verbose=args.verbose, signing_key=key)
    srv = Server(sim, cfg)
    if args.mission:
        from .missions import load_wpl
        try:
            srv.missions.stored[0] = load_wpl(args.mission)
        except (OSError, ValueError) as exc:
            ap.error(f"--mission {args.mission}: {exc}")

    def stop(signum, frame):
        srv.running = False

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    print(f"sitl_stub ready autopilot={autopilot} vehicle={args.vehicle.lower()} companion={cfg.bind}:{srv.companion.port}"
          f"->{cfg.companion_remote[0]}:{cfg.companion_remote[1]} gcs={cfg.bind}:{srv.gcs.port}"
          f"->{cfg.gcs_remote[0]}:{cfg.gcs_remote[1]} lockstep={int(cfg.lockstep)} speed={cfg.speed:g}"
          + (" signing=1" if key else ""),
          flush=True)
    try:
        srv.run()
    finally:
        print(srv.stats_line(), file=sys.stderr, flush=True)
        srv.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())

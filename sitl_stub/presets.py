"""Vehicle presets for the plant, with the source of every number.

A preset is a frozen :class:`VehicleParams`.  Geometry, mass, inertia and the rotor constants are
copied from the PX4 simulation models so that the in-repo plant flies like the vehicle a PX4 SITL
user knows; the rate-loop gains are PX4's defaults (``mc_rate_control_params.c``).  Numbers that
no model file gives (body drag, motor lag of a real ESC/motor) are marked as estimates and say how
they were estimated.

Frames: rotor positions are in the body FRD frame (x forward, y right, z down), in metres.
The Gazebo files are FLU (y left), so their y is negated here.  ``rotor_spin`` is the sign of
the rotor's reaction torque about body +z (FRD down): a rotor spinning counter-clockwise seen
from above (Gazebo ``ccw``) pushes the body clockwise seen from above, i.e. +yaw in FRD.

PX4 quad-X motor order (the same in both models): 0 front-right CCW, 1 back-left CCW,
2 front-left CW, 3 back-right CW.

Derived quantities (properties): per-rotor maximum thrust ``motor_constant * max_rot_velocity^2``,
``thrust_to_weight``, the drag coefficient ``c = rho Cd A / (2 m)`` of delta(v) = -c |v| v, and
the torque per unit of normalised rate-loop output (``torque_scale``), which follows PX4's
control-allocation normalisation (see ``VehicleParams.torque_scale``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

from vtol_offboard.gains import GRAVITY

from .sensors import SensorParams

DATA_DIR = Path(__file__).resolve().parent / "data"

AIR_DENSITY = 1.225  # kg/m^3, ISA sea level


@dataclass(frozen=True)
class VehicleParams:
    """Everything the plant needs to know about one quadrotor (X configuration, 4 rotors)."""

    name: str
    mass: float                                   # kg
    inertia: tuple[float, float, float]           # Ixx, Iyy, Izz about FRD axes, kg m^2
    rotor_positions: tuple[tuple[float, float], ...]   # (x, y) FRD, m, 4 rotors
    rotor_spin: tuple[int, ...]                   # +1: reaction torque along +z FRD (ccw rotor)
    motor_constant: float                         # N / (rad/s)^2  (thrust = k w^2)
    max_rot_velocity: float                       # rad/s
    moment_constant: float                        # m: yaw reaction torque per newton of thrust
    motor_time_constant: float = 0.03             # s, first-order lag of each rotor's thrust
    hover_thrust: float = 0.5                     # MPC_THR_HOVER: normalised thrust that hovers
    thr_min: float = 0.12                         # MPC_THR_MIN (land detector's low-thrust test)
    # Body-rate PID, PX4 defaults (mc_rate_control_params.c): output is normalised torque.
    rate_p: tuple[float, float, float] = (0.15, 0.15, 0.2)    # MC_ROLLRATE_P, MC_PITCHRATE_P, MC_YAWRATE_P
    rate_i: tuple[float, float, float] = (0.2, 0.2, 0.1)      # MC_*RATE_I
    rate_d: tuple[float, float, float] = (0.003, 0.003, 0.0)  # MC_*RATE_D
    rate_ff: tuple[float, float, float] = (0.0, 0.0, 0.0)     # MC_*RATE_FF
    rate_k: tuple[float, float, float] = (1.0, 1.0, 1.0)      # MC_*RATE_K
    rate_int_lim: tuple[float, float, float] = (0.3, 0.3, 0.3)  # MC_RR/PR/YR_INT_LIM
    drag_area: float = 0.05                       # Cd * A, m^2 (estimate, see presets)
    air_density: float = AIR_DENSITY
    land_detect_time: float = 1.0                 # s on the ground with low thrust -> landed
    torque_scale_override: tuple[float, float, float] | None = None  # N m per normalised unit
    # ---- what the real stacks showed (bench/identify_real.py, sitl_stub/data/real_*.json) ----
    # The defaults keep the original, idealised plant; the px4-sih / arducopter presets set them.
    thrust_curve: tuple[float, float, float] | None = None   # a/g = c0 + c1 u + c2 u^2; None: linear via hover
    reported_hover_thrust: float | None = None    # what the stack's hover parameter says, if not the truth
    drag_linear: float = 0.0                      # 1/s: extra drag -k v_air per unit mass (SIH_KDV / SIH_MASS)
    angular_damping: float = 0.0                  # N m per rad/s: torque -k omega (SIH_KDW)
    command_delay: float = 0.0                    # s: pure delay of every command (link + stack scheduling)
    rate_sp_tc: tuple[float, float, float] = (0.0, 0.0, 0.0)     # s: first-order shaping of the rate setpoint
    rate_sp_accel: tuple[float, float, float] = (0.0, 0.0, 0.0)  # rad/s^2: its acceleration limit (0: none)
    rate_out_lpf_hz: tuple[float, float, float] = (0.0, 0.0, 0.0)  # Hz: one-pole low-pass of the PID output
    gyro_lpf_hz: float = 0.0                      # Hz: 2-pole low-pass of the rate the PID sees (0: none)

    # ---- derived -------------------------------------------------------------------------
    @property
    def rotor_max_thrust(self) -> float:
        """N, one rotor at max_rot_velocity."""
        return self.motor_constant * self.max_rot_velocity ** 2

    @property
    def weight(self) -> float:
        return self.mass * GRAVITY

    @property
    def thrust_to_weight(self) -> float:
        return len(self.rotor_positions) * self.rotor_max_thrust / self.weight

    @property
    def drag_coefficient(self) -> float:
        """c [1/m] of the per-unit-mass drag delta(v) = -c |v| v (Assumption 1: c1 = c)."""
        return self.air_density * self.drag_area / (2.0 * self.mass)

    @property
    def torque_scale(self) -> tuple[float, float, float]:
        """N m produced by a normalised torque command of 1 on each axis (roll, pitch, yaw).

        PX4's control allocation (ControlAllocationPseudoInverse, normalize_rpy) scales the
        roll and pitch columns of the pseudo-inverse mix to the same factor, chosen so that the
        larger of the two columns has squared norm n/2 (entries of magnitude 1/sqrt(2) for a
        symmetric quad), and the yaw column so that its largest entry is 1.  A normalised
        command of 1 therefore asks each motor for +-(that entry) x its full thrust range.
        Computed here from the same geometry, so the PX4 default gains see the same loop gain
        as on a PX4 vehicle with this geometry.
        """
        if self.torque_scale_override is not None:
            return self.torque_scale_override
        n = len(self.rotor_positions)
        tmax = self.rotor_max_thrust
        mix = self.allocation_inverse()          # motor thrust [N] per (T, L, M, N)
        col_roll = [row[1] / tmax for row in mix]   # motor output (0..1) per N m
        col_pitch = [row[2] / tmax for row in mix]
        col_yaw = [row[3] / tmax for row in mix]
        # PX4 divides the mix columns by these factors; a normalised unit is then 1/factor N m.
        norm_r = math.sqrt(sum(c * c for c in col_roll) / (n / 2.0))
        norm_p = math.sqrt(sum(c * c for c in col_pitch) / (n / 2.0))
        rp = max(norm_r, norm_p)
        yaw = max(abs(c) for c in col_yaw)
        return (1.0 / rp, 1.0 / rp, 1.0 / yaw)

    def allocation_inverse(self) -> list[list[float]]:
        """Rows per rotor: thrust [N] per unit of (total thrust N, roll, pitch, yaw torque N m).

        Inverse of the effectiveness matrix B with rows sum(T_i) = T, sum(-y_i T_i) = L,
        sum(x_i T_i) = M, sum(k_m s_i T_i) = N (thrust along -z FRD at (x_i, y_i)).
        """
        import numpy as np  # construction time only, never on the step path

        B = np.array([
            [1.0] * len(self.rotor_positions),
            [-y for _, y in self.rotor_positions],
            [x for x, _ in self.rotor_positions],
            [self.moment_constant * s for s in self.rotor_spin],
        ])
        return np.linalg.pinv(B).tolist()

    def with_(self, **changes) -> "VehicleParams":
        """A copy with some fields changed (dataclasses.replace)."""
        return replace(self, **changes)


# ---- PX4 iris ---------------------------------------------------------------------------
# Source: PX4/PX4-SITL_gazebo-classic models/iris/iris.sdf.jinja
#   base_link mass 1.5 kg, inertia ixx 0.029125, iyy 0.029125, izz 0.055225;
#   rotor joints (FLU): rotor_0 (0.13, -0.22) ccw, rotor_1 (-0.13, 0.20) ccw,
#   rotor_2 (0.13, 0.22) cw, rotor_3 (-0.13, -0.20) cw;
#   motor model: motorConstant 5.84e-06, maxRotVelocity 1100, momentConstant 0.06,
#   timeConstantUp 0.0125, timeConstantDown 0.025 (of rotor *speed*).
# -> rotor max thrust 7.07 N, thrust-to-weight 1.92.
# Motor lag: Gazebo's 12.5/25 ms up/down act on an idealised rotor speed; 30 ms for the thrust of
# a real 10-inch prop on its ESC is in the 20-50 ms range measured on such vehicles (estimate).
# Drag: Cd*A ~ 0.05 m^2 (0.47 m x 0.11 m frame side plus arms/props, Cd ~ 1; estimate), giving
# c = 0.0204 1/m: about 2 m/s^2 of drag deceleration at 10 m/s.
IRIS = VehicleParams(
    name="iris",
    mass=1.5,
    inertia=(0.029125, 0.029125, 0.055225),
    rotor_positions=((0.13, 0.22), (-0.13, -0.20), (0.13, -0.22), (-0.13, 0.20)),
    rotor_spin=(1, 1, -1, -1),
    motor_constant=5.84e-06,
    max_rot_velocity=1100.0,
    moment_constant=0.06,
    motor_time_constant=0.03,
    hover_thrust=0.5,
    drag_area=0.05,
)

# ---- PX4 x500 (Holybro X500 in Gazebo "gz") --------------------------------------------
# Source: PX4/PX4-gazebo-models models/x500_base/model.sdf (mass 2.0 kg, inertia ixx 0.021667,
#   iyy 0.021667, izz 0.04; rotors (FLU) rotor_0 (0.174,-0.174) ccw, rotor_1 (-0.174,0.174) ccw,
#   rotor_2 (0.174,0.174) cw, rotor_3 (-0.174,-0.174) cw) and models/x500/model.sdf
#   (MulticopterMotorModel: motorConstant 8.54858e-06, maxRotVelocity 1000, momentConstant 0.016,
#   timeConstantUp 0.0125, timeConstantDown 0.025).
# -> rotor max thrust 8.55 N, thrust-to-weight 1.74.
# Drag: Cd*A ~ 0.06 m^2 (estimate, larger frame and landing gear than iris).
X500 = VehicleParams(
    name="x500",
    mass=2.0,
    inertia=(0.02166666666666667, 0.02166666666666667, 0.04000000000000001),
    rotor_positions=((0.174, 0.174), (-0.174, -0.174), (0.174, -0.174), (-0.174, 0.174)),
    rotor_spin=(1, 1, -1, -1),
    motor_constant=8.54858e-06,
    max_rot_velocity=1000.0,
    moment_constant=0.016,
    motor_time_constant=0.03,
    hover_thrust=0.5,
    drag_area=0.06,
)

# ---- the real stacks (issue 11 item 4) ------------------------------------------------------
# Each preset has three kinds of numbers:
#   [src]  the stack's own parameter or code (cited),
#   [rec]  recorded from the running stack by bench/identify_real.py, in sitl_stub/data/real_*.json,
#   [fit]  fitted to that recording by bench/fit_presets.py (the few numbers no source gives).
# tests/test_presets_real.py flies the recorded experiments on these presets and holds them to
# the recording.

# PX4 SITL with SIH (PX4-Autopilot 752ecd3d1b, airframe 10040 sihsim_quadx): the SIH physics
# (src/modules/simulation/simulator_sih/sih.cpp, sih_params.yaml) is the plant's own model:
# thrust T = SIH_T_MAX u per rotor (linear), first-order motor lag SIH_T_TAU, linear drag
# -SIH_KDV v, angular damping -SIH_KDW omega, yaw torque SIH_Q_MAX u; PX4's rate loop with its
# defaults, including the 2 Hz yaw-torque low-pass.
PX4_SIH = VehicleParams(
    name="px4-sih",
    mass=1.0,                                     # [src] SIH_MASS
    inertia=(0.025, 0.025, 0.03),                 # [src] SIH_IXX, SIH_IYY, SIH_IZZ
    # [src] SIH_L_ROLL = SIH_L_PITCH = 0.2 m; PX4 quad-X order (CA_ROTOR*_PX/PY of 10040)
    rotor_positions=((0.2, 0.2), (-0.2, -0.2), (0.2, -0.2), (-0.2, 0.2)),
    rotor_spin=(1, 1, -1, -1),                    # [src] sih.cpp: yaw = Q_MAX (u0 + u1 - u2 - u3)
    motor_constant=5.0e-6, max_rot_velocity=1000.0,   # -> 5 N per rotor: [src] SIH_T_MAX
    moment_constant=0.02,                         # [src] SIH_Q_MAX / SIH_T_MAX = 0.1 / 5
    motor_time_constant=0.05,                     # [src] SIH_T_TAU (recorded thrust lag: 0.055 s)
    hover_thrust=0.4906,                          # [rec] thrust_curve.fit (SIH: 9.80665 / 20 = 0.4903)
    reported_hover_thrust=0.5,                    # [rec] params_at_boot MPC_THR_HOVER (PX4 default)
    thr_min=0.12,                                 # [src] MPC_THR_MIN
    # rate PID: [src] MC_*RATE_P/I/D/K, MC_*_INT_LIM as read from the stack (params_at_boot)
    rate_p=(0.15, 0.15, 0.2), rate_i=(0.2, 0.2, 0.1), rate_d=(0.003, 0.003, 0.0),
    drag_area=0.0,                                # SIH has no quadratic drag
    drag_linear=1.0,                              # [src] SIH_KDV / SIH_MASS (recorded vertical: 1.14)
    angular_damping=0.025,                        # [src] SIH_KDW
    rate_out_lpf_hz=(0.0, 0.0, 2.0),              # [src] MC_YAW_TQ_CUTOFF (mc_rate_control_params.c)
    gyro_lpf_hz=40.0,                             # [src] IMU_GYRO_CUTOFF (2-pole)
    command_delay=0.0,                            # [fit]
)

# ArduCopter SITL (ArduPilot 265753db8b + 90700977c5, built-in physics, --model +,
# Tools/autotest/default_params/copter.parm).  The SITL frame is libraries/SITL/SIM_Frame's
# default model: a "+" quad of 3.0 kg and 0.35 m diagonal whose motor curve is the same
# MOT_THST_EXPO = 0.65 that ArduCopter linearises, so the recorded thrust curve is nearly
# linear.  ArduCopter's body-rate input goes through its input shaping (acceleration limits
# ATC_ACCEL_*_MAX) and an attitude hold on the integrated target (ATC_ANG_*_P); its rate PIDs
# are ATC_RAT_*.  The plant's PX4-like PID with these numbers plus [fit] scale factors
# reproduces the recorded steps (it is not ArduPilot's controller line by line: no D/target
# filters, the yaw error filter ATC_RAT_YAW_FLTE is a one-pole output filter here).
ARDUCOPTER = VehicleParams(
    name="arducopter",
    mass=3.0,                                     # [src] SIM_Frame.h default_model.mass
    inertia=(0.045, 0.045, 0.08),                 # estimate (SITL derives it); its effect is in torque_scale_override
    # [src] SIM_Frame.cpp quad_plus_motors: MOT_1 right (90 deg), MOT_2 left, MOT_3 front, MOT_4 back;
    # arms = diagonal_size / 2 = 0.175 m
    rotor_positions=((0.0, 0.175), (0.0, -0.175), (0.175, 0.0), (-0.175, 0.0)),
    rotor_spin=(1, 1, -1, -1),                    # [src] MOT_1, MOT_2 CCW; MOT_3, MOT_4 CW
    # 20.3 N per rotor: [rec] thrust_curve at u = 1 (2.76 g; the recording went up to u = 0.8)
    motor_constant=2.03e-5, max_rot_velocity=1000.0,
    moment_constant=0.03,                         # estimate (yaw authority is in torque_scale_override)
    motor_time_constant=0.0048,                   # [fit] (the recorded thrust lag, 0.010 s + 0.010 s dead
                                                  # time, is mostly INS_ACCEL_FILTER's: see SENSOR_PRESETS)
    hover_thrust=0.3595,                          # [rec] root of thrust_curve
    reported_hover_thrust=0.39,                   # [src] copter.parm MOT_THST_HOVER (what the stack says)
    thrust_curve=(-0.111, 3.215, -0.344),         # [rec] a/g = c0 + c1 u + c2 u^2, quadratic fit of thrust_curve
    thr_min=0.15,                                 # [src] MOT_SPIN_MIN (land detector's low-thrust test)
    # rate PID: [src] ATC_RAT_RLL/PIT/YAW_P, _I, _D, _FF, _IMAX (params_at_boot)
    # (D: 0.0036 [src] x 0.575 [fit])
    rate_p=(0.135, 0.135, 0.3), rate_i=(0.135, 0.135, 0.02), rate_d=(0.00207, 0.00207, 0.0),
    rate_int_lim=(0.5, 0.5, 0.5),
    rate_sp_accel=(19.199, 19.199, 4.712),        # [src] ATC_ACCEL_R/P/Y_MAX 110000/110000/27000 cdeg/s^2
    rate_out_lpf_hz=(0.0, 0.0, 1.16),             # [fit] (stands for ATC_RAT_YAW_FLTE 2.5 Hz, an error filter there)
    torque_scale_override=(28.494, 28.494, 1.5885),   # [fit] N m per unit of PID output (with the inertia above)
    gyro_lpf_hz=20.0,                             # [src] INS_GYRO_FILTER (HIGHRES_IMU gyro 11 ms behind SIM_STATE)
    drag_area=0.0,
    drag_linear=0.57,                             # [rec] thrust_curve.vertical_drag_per_s (assumed isotropic)
    command_delay=0.002,                          # [fit]
)

PRESETS = {"iris": IRIS, "x500": X500, "px4-sih": PX4_SIH, "arducopter": ARDUCOPTER}

# Which flight-stack personality a preset implies when none is given (python -m sitl_stub).
AUTOPILOT_OF = {"arducopter": "ardupilot"}

# Sensor presets: what HIGHRES_IMU / LOCAL_POSITION_NED look like on that stack.  iris and
# x500 keep the idealised defaults (SensorParams()).  [rec] numbers: sitl_stub/data/real_*.json.
SENSOR_PRESETS = {
    "px4-sih": SensorParams(
        # [rec] highres_imu.noise: std per sample x sqrt(0.004 s), lag-1 correlation 0.42-0.54
        gyro_noise_density=(0.00687, 0.00335, 0.00134),
        acc_noise_density=(0.0221, 0.0753, 0.0624),
        imu_noise_lag1=0.45,
        gyro_random_walk=0.0, acc_random_walk=0.0,
        mag_rate_hz=14.27,                        # [rec] highres_imu.mag.fresh_rate_hz (fresh in 6.4 % of samples)
        imu_loss_p=0.128, imu_loss_q=0.0,         # [rec] highres_imu.stack_time.losses (isolated, 11 %)
        estimate_rate_hz=50.0,                    # [rec] local_position_ned: changes at 50 Hz
        # [rec] local_position_ned.white_noise: the velocity's (0.0024, 0.0081, 0.0067 m/s per
        # 20 ms) is the integrated accelerometer noise, so it is modelled as that
        estimate_imu_noise_tau=1.0,
        estimate_pos_noise=(0.0003, 0.0005, 0.0003),
        # [rec] estimate.velocity_error_mps std and corr_time_s per N, E, D; the position leak gives
        # position_error_m std (bench/fit_presets.py wander_numbers)
        estimate_wander_vel_std=(0.1542, 0.3134, 0.1538), estimate_wander_vel_tau=(3.74, 4.08, 4.4),
        estimate_wander_pos_tau=(0.87, 0.84, 2.76),
        # [rec] raw LOCAL_POSITION_NED vs HIL_STATE_QUATERNION in the 4 s before take-off:
        # velocity error std 0.02 / 0.045 / 0.043 m/s, ~15 % of the hold's
        estimate_wander_ground_scale=0.15,
        # ---- the raw GPS and the baro (issue 18): [rec] sitl_stub/data/gps_px4-sih.json
        # (bench/measure_gps.py, docs/gps.md), [src] simulation/sensor_gps_sim/SensorGpsSim.cpp
        gps_noise_in_estimate=False,              # the wander above is the estimate's error
        gps_rate_hz=8.0,                          # [src] ScheduleOnInterval(125_ms); [rec] 7.94 Hz, gap p50 125 ms
        gps_delay_s=0.0,                          # [rec] latency -5 ms (position), +5 ms (velocity) vs truth
        # [src] lat/lon + degrees(wgn 0.2 / R): east 0.2 cos(47.4 deg) at the default home;
        # [rec] std N 0.212, E 0.134 m at rest, white (lag-1 autocorrelation -0.03, -0.02)
        gps_pos_noise_xy=(0.2, 0.135), gps_pos_noise_tau=0.0,
        gps_pos_noise_z=0.5,                      # [src] alt + wgn 0.5; [rec] std 0.50 m
        gps_vel_noise=(0.06, 0.077, 0.158),       # [src] noiseGauss3f; [rec] std N 0.061, E 0.080 m/s
        gps_eph=0.9, gps_epv=1.78,                # [src] eph, epv; [rec] h_acc 900 mm, v_acc 1780 mm
        gps_hdop=0.7, gps_vdop=1.1,               # [src] hdop, vdop; [rec] GPS_RAW_INT eph 70, epv 110
        gps_vel_acc=0.4,                          # [rec] vel_acc 400 mm/s (s_variance_m_s)
        gps_satellites=10, gps_fix_type=3,        # [rec] SIM_GPS_USED 10; fix_type 3
        baro_rate_hz=10.0,                        # [rec] bits 9/11/12 in 10.0 % of a 100 Hz stream (9.9 Hz)
        baro_alt_noise=0.062,                     # [rec] pressure_alt std at rest 0.062 m, white (lag-1 0.03)
        baro_alt_offset_m=0.35,                   # [rec] pressure_alt (AMSL) 488.35 m against truth 488.00 m
        baro_pressure_pa=True,                    # [rec] abs_pressure 95595 (Pa, not hPa)
        baro_temperature_c=15.0,                  # [rec] temperature 15.0 constant
        baro_delay_s=0.035,                       # [rec] pressure_alt 30 ms / 40 ms behind the truth (two runs)
        no_aid_mode="freeze",                     # [rec] EKF2_GPS_CTRL = 0: LOCAL_POSITION_NED held (2 cm in 15 s)
        estimate_h_accuracy=0.29,                 # [rec] ESTIMATOR_STATUS pos_horiz_accuracy p50 0.290 (p5 0.284, p95 0.298)
    ),
    "arducopter": SensorParams(
        gyro_noise_density=(5.0e-5, 5.0e-5, 6.0e-6),   # [rec] highres_imu.noise (tiny, and low-passed)
        acc_noise_density=(3.8e-5, 3.8e-5, 1.3e-4),
        gyro_random_walk=0.0, acc_random_walk=0.0,
        mag_rate_hz=10.0,                         # [rec] highres_imu.mag.changed_rate_hz
        mag_always_flagged=True,                  # [rec] fields_updated 8191 on every sample
        gyro_reports_filtered=True,               # [rec] HIGHRES_IMU gyro lags SIM_STATE's by 11 ms
        acc_lpf_hz=20.0,                          # [src] INS_ACCEL_FILTER (the thrust steps' 10 ms dead time)
        # [rec] as for px4-sih: millimetres, not decimetres
        estimate_wander_vel_std=(0.001, 0.0015, 0.0005), estimate_wander_vel_tau=(2.74, 1.55, 2.52),
        estimate_wander_pos_tau=(3.46, 9.7, 45.31),
        gps_pos_noise_xy=0.0, gps_pos_noise_z=0.0, gps_vel_noise=0.0,  # [rec] 0.00 m from the truth at rest
        # ---- the raw GPS and the baro (issue 18): [rec] sitl_stub/data/gps_arducopter.json
        # (bench/measure_gps.py, docs/gps.md).  GPS_RAW_INT repeats each fix at the asked rate
        # (the ArduPilot personality in mavlink_io.py does that).
        gps_noise_in_estimate=False,
        gps_rate_hz=5.0,                          # [rec] time_usec steps 200 ms (5.0 fixes/s, 2.0 messages per fix at 10 Hz)
        gps_delay_s=0.15,                         # [rec] a fix's first copy 150 ms (155 ms in the first run) behind the truth, its repeat 100 ms later
        gps_eph=0.3, gps_epv=0.3,                 # [rec] h_acc 300 mm, v_acc 300 mm
        gps_hdop=1.21, gps_vdop=2.0,              # [rec] GPS_RAW_INT eph 121, epv 200
        gps_vel_acc=0.0,                          # [rec] vel_acc 0
        gps_satellites=10, gps_fix_type=6,        # [rec] 10 satellites, fix_type 6
        baro_rate_hz=10.0,                        # [rec] pressure_alt changes at 10.0 Hz while climbing
        baro_alt_noise=0.0,                       # [rec] pressure_alt constant at rest
        baro_always_flagged=True,                 # [rec] fields_updated 8191 in every sample
        baro_temperature_c=30.9,                  # [rec] 30.7-31.1 degC
        # [rec] EK3_SRC1_POSXY = VELXY = 0: LOCAL_POSITION_NED dead-reckons (0.86 m/s after 15 s on
        # the ground: 0.057 m/s^2) and stops 15 s after the last fused fix
        no_aid_mode="drift", dead_reckoning_accel=0.057, no_aid_invalid_after=15.0,
    ),
}


def sensor_preset(name: str) -> SensorParams:
    """The sensor preset of vehicle ``name`` (SensorParams() for the idealised iris / x500)."""
    return SENSOR_PRESETS.get(name.lower(), SensorParams())


def autopilot_of(name: str) -> str:
    """The personality a vehicle preset implies: "ardupilot" for arducopter, else "px4"."""
    return AUTOPILOT_OF.get(name.lower(), "px4")


def data_path(name: str) -> Path:
    """sitl_stub/data/real_<name>.json: the recording a real-stack preset is held to."""
    return DATA_DIR / f"real_{name.lower()}.json"




def preset(name: str) -> VehicleParams:
    """The preset called ``name`` (case-insensitive); ValueError listing the choices."""
    try:
        return PRESETS[name.lower()]
    except KeyError:
        raise ValueError(f"unknown vehicle preset {name!r}; choose one of {sorted(PRESETS)}") from None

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

from vtol_offboard.gains import GRAVITY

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

PRESETS = {"iris": IRIS, "x500": X500}


def preset(name: str) -> VehicleParams:
    """The preset called ``name`` (case-insensitive); ValueError listing the choices."""
    try:
        return PRESETS[name.lower()]
    except KeyError:
        raise ValueError(f"unknown vehicle preset {name!r}; choose one of {sorted(PRESETS)}") from None

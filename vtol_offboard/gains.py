"""Controller gains and the conditions the paper puts on them.

Condition (27), k_p + k_v < g, keeps the desired acceleration mu_d away from the extraction
singularity L of eq. (18), so the thrust u_t stays inside the band (28).  Theorem 1 then asks
for k_1, gamma_1, gamma_2 "large enough", with no closed-form bound usable in the field: that
part is checked by simulation in ``certify.py``.

Pure: no I/O, imported by the controller.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

GRAVITY = 9.80665  # m/s^2, standard gravity (g of eq. (10))


@dataclass(frozen=True)
class Gains:
    """Gains of eqs. (26), (34)-(36).

    kp [1/s^2 . m] and kv [1/s] scale the bounded position and velocity terms of mu_d (26);
    k1 [1/s] is the bandwidth of the adaptive state v_hat (36); gamma1 weights the
    magnetometer and gamma2 the accelerometer correction in beta (35).

    Defaults chosen by ``vtol-offboard gains search`` on the repository's iris plant (PX4 rate
    loop, 30 ms rotor lag, GPS-following position estimate, 66 deg field inclination, body rates
    clipped at the daemon's 6 rad/s): the procedure, the grids and the tables are in
    docs/gains.md.  kp=2, kv=3 keep the tilt demand of mu_d (26) moderate (|mu_d| < 5 m/s^2);
    k1=20 is the bandwidth of v_hat (36) (k1=10 lost seeds, k1=30 needs gamma2 <= 0.3);
    gamma2 is two orders below what an idealised inner loop tolerates (FRAMES.md reports
    gamma2 = 2 there): in beta (35) it is multiplied by k1 |b2|^2 ~ 20 * 96, and k1 gamma2 = 30
    already flips the vehicle in a limit cycle on this plant (0/40 converged), so gamma2 = 0.3
    keeps a factor ~5 from that cliff.
    """

    kp: float = 2.0
    kv: float = 3.0
    k1: float = 20.0
    gamma1: float = 3.0
    gamma2: float = 0.3

    def validate(self, g: float = GRAVITY) -> "Gains":
        """Raise ``ValueError`` naming the violated condition; return self when valid."""
        for name, value in asdict(self).items():
            if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
                raise ValueError(f"gain {name} must be a finite number, got {value!r}")
            if value <= 0.0:
                raise ValueError(f"gain {name} must be positive (Theorem 1), got {value}")
        if not self.kp + self.kv < g:
            raise ValueError(
                f"gains violate condition (27) kp + kv < g: kp + kv = {self.kp + self.kv:g} "
                f">= g = {g:g} (the thrust could vanish and the attitude extraction (19)-(21) "
                f"would reach its singularity)"
            )
        return self

    def thrust_bounds(self, g: float = GRAVITY) -> tuple[float, float]:
        """(c_t_lower, c_t_upper) of eq. (28), m/s^2: u_t never leaves this band."""
        return g - self.kp - self.kv, g + self.kp + self.kv

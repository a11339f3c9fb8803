"""Wind for the plant: steady wind, discrete (1 - cos) gusts and Dryden-like turbulence.

``WindModel.velocity(t) -> (wn, we, wd)`` [m/s, NED, the velocity *of the air*] is a pure
function of simulation time: no hidden filter state, so the same seed gives the same wind
whatever the order or rate of the queries (the plant samples it every 10 ms).

* steady: a constant vector.
* gusts: the (1 - cos) discrete gust of MIL-F-8785C (full-wavelength form),
  w(t) = A/2 (1 - cos(2 pi (t - t0) / duration)) for t0 <= t <= t0 + duration, 0 outside:
  peak A at mid-gust, smooth start and end.
* turbulence: Dryden spectra (MIL-F-8785C, low altitude form) realised as a sum of sinusoids
  with seeded random phases.  For airspeed V and scale length L the longitudinal spectrum is
  Phi_u(w) = sigma^2 (2 L / pi V) / (1 + (L w / V)^2) (w in rad/s; one-sided), the lateral and
  vertical ones Phi_v(w) = sigma^2 (L / pi V) (1 + 3 (L w / V)^2) / (1 + (L w / V)^2)^2.
  Frequencies are spread logarithmically between 0.01 and 20 rad/s; each component's amplitude
  is sqrt(2 Phi(w_k) dw_k), so the variance of each axis is close to sigma^2 (checked in tests).
  Axes: longitudinal along the mean (steady) wind's horizontal direction, or north if none.
  Defaults: light turbulence at low altitude, sigma = 0.5 m/s, L = 50 m, V = 5 m/s
  (MIL-F-8785C gives sigma_w = 0.1 W20 at low altitude: W20 = 15 knots -> 0.77 m/s "light").

The model is evaluated at 100 Hz by the plant, far above the turbulence bandwidth.
"""
from __future__ import annotations

import math
import random
from dataclasses import dataclass


@dataclass(frozen=True)
class Gust:
    """One (1 - cos) gust: starts at ``t0`` [s], lasts ``duration`` [s], peak ``amplitude`` NED m/s."""

    t0: float
    duration: float
    amplitude: tuple = (0.0, 0.0, 0.0)

    def velocity(self, t: float) -> tuple:
        tau = t - self.t0
        if tau <= 0.0 or tau >= self.duration:
            return (0.0, 0.0, 0.0)
        s = 0.5 * (1.0 - math.cos(2.0 * math.pi * tau / self.duration))
        a = self.amplitude
        return (a[0] * s, a[1] * s, a[2] * s)


class WindModel:
    """Steady + gusts + (optional) Dryden turbulence, seeded, a function of time only."""

    def __init__(self, steady=(0.0, 0.0, 0.0), gusts=(), turbulence_sigma: float = 0.0,
                 turbulence_length: float = 50.0, airspeed: float = 5.0,
                 n_components: int = 24, seed: int = 0):
        self.steady = tuple(float(c) for c in steady)
        self.gusts = list(gusts)
        self.turbulence_sigma = float(turbulence_sigma)
        self.turbulence_length = float(turbulence_length)
        self.airspeed = max(float(airspeed), 0.1)
        self.seed = seed
        self._components: list[tuple] = []   # (omega, a_long, phase_long, a_lat, ph_lat, a_vert, ph_vert)
        hn, he = self.steady[0], self.steady[1]
        h = math.hypot(hn, he)
        self._long = (hn / h, he / h) if h > 1e-9 else (1.0, 0.0)
        if self.turbulence_sigma > 0.0 and n_components > 0:
            self._build(n_components, random.Random(f"wind-{seed}"))

    def _build(self, n: int, rng: random.Random):
        sig2 = self.turbulence_sigma ** 2
        L, V = self.turbulence_length, self.airspeed
        w_lo, w_hi = 0.01, 20.0
        edges = [w_lo * (w_hi / w_lo) ** (k / n) for k in range(n + 1)]
        for k in range(n):
            w = math.sqrt(edges[k] * edges[k + 1])
            dw = edges[k + 1] - edges[k]
            x = (L * w / V) ** 2
            phi_u = sig2 * (2.0 * L / (math.pi * V)) / (1.0 + x)
            phi_v = sig2 * (L / (math.pi * V)) * (1.0 + 3.0 * x) / (1.0 + x) ** 2
            au = math.sqrt(2.0 * phi_u * dw)
            av = math.sqrt(2.0 * phi_v * dw)
            self._components.append((w, au, rng.uniform(0, 2 * math.pi),
                                     av, rng.uniform(0, 2 * math.pi),
                                     av, rng.uniform(0, 2 * math.pi)))

    def turbulence(self, t: float) -> tuple:
        """Turbulent part only (NED m/s)."""
        u = v = w = 0.0
        for om, au, pu, av, pv, aw, pw in self._components:
            u += au * math.sin(om * t + pu)
            v += av * math.sin(om * t + pv)
            w += aw * math.sin(om * t + pw)
        cn, ce = self._long
        # longitudinal along the mean wind, lateral 90 deg to its right, vertical down
        return (u * cn - v * ce, u * ce + v * cn, w)

    def velocity(self, t: float) -> tuple:
        wn, we, wd = self.steady
        for g in self.gusts:
            gn, ge, gd = g.velocity(t)
            wn += gn; we += ge; wd += gd
        if self._components:
            tn, te, td = self.turbulence(t)
            wn += tn; we += te; wd += td
        return (wn, we, wd)

"""seed-1's sliding-mode controllers: first order (eq. 51-52) and impedance adaptive (eq. 19-24)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from rig.reference.common import CtlIn, CtlOut, Model, sign


def smc_step(k: tuple[float, float], h: tuple[float, float], x: CtlIn) -> CtlOut:
    """tau = -K sign(delta + H delta_dot), sign(0) = 0."""
    out = CtlOut()
    for j in range(2):
        s = (x.q[j] - x.qd[j]) + h[j] * x.ddelta[j]
        out.s[j] = s
        out.tau[j] = -k[j] * sign(s)
        out.k_a[j] = k[j]
    return out


@dataclass
class AsmcParams:
    h: tuple[float, float]
    ktr0: tuple[float, float]
    kc0: tuple[float, float]
    k_plus: float
    mu: float
    adapt_m: tuple[float, float]
    gamma0: float
    gamma1: float
    alpha: float
    lam: float
    eps: float
    eps_s: float
    ratio_tau: float
    yield_: bool = False


class Asmc:
    """Impedance adaptive SMC, spec/controllers.md eq. 19-24 (see ctl_asmc.h)."""

    def __init__(self, p: AsmcParams, model: Model) -> None:
        self.p, self.model = p, model
        self.ktr = list(p.ktr0)
        self.kc = list(p.kc0)
        self.rho = [0.5, 0.5]

    def step(self, x: CtlIn) -> CtlOut:
        p, m = self.p, self.model.m
        s = [(x.q[j] - x.qd[j]) + p.h[j] * x.ddelta[j] for j in range(2)]
        norm_s = math.hypot(s[0], s[1])
        qv2 = x.q[0] ** 2 + x.q[1] ** 2 + x.dq[0] ** 2 + x.dq[1] ** 2
        nu = 1.0 + p.lam * math.sqrt(p.eps + qv2)
        out = CtlOut()
        for j in range(2):
            unit = s[j] / (norm_s + p.eps_s)
            pi_tr = x.ddelta[j] - p.h[j] * x.ddqd[j]  # eq. 22
            pi_c = x.ddelta[j] + (0.0 if p.yield_ else p.h[j] * x.f_hat[j] / m[j])
            tau_tr = -self.ktr[j] * nu * unit - pi_tr
            tau_c = -self.kc[j] * nu * unit - pi_c
            v = x.w * tau_tr + (1.0 - x.w) * tau_c
            out.tau[j] = m[j] * v / p.h[j]  # eq. 19, interpretation
            out.s[j] = s[j]
            out.k_a[j] = self.ktr[j]
            out.k_b[j] = self.kc[j]
        rate = p.gamma0 + p.gamma1 * math.sqrt(qv2)
        a = x.dt / (p.ratio_tau + x.dt) if p.ratio_tau > 0 else 1.0
        for j in range(2):
            self.rho[j] += a * (abs(s[j]) / (norm_s + p.eps_s) - self.rho[j])
            for gains in (self.ktr, self.kc):
                k = gains[j]
                # eq. 23
                dk = (rate * k * (self.rho[j] - p.alpha) - p.adapt_m[j] * max(k - p.k_plus, 0.0)
                      + p.adapt_m[j] * max(p.mu - k, 0.0))
                gains[j] = k + x.dt * dk
        return out

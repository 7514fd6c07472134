"""Interaction-torque estimation from exactly what the firmware receives.

Per joint, a Kalman filter on x = [theta, omega, tau_ext] (rad, rad/s, N.m):

    theta' = omega
    omega' = (u + tau_ext) / M,     u = tau_m + g(q) - F(omega_hat)
    tau_ext' = w,                   w ~ N(0, q_tau)   (random walk)

with tau_m = Kt_out * I from the current-sensor counts (the firmware's own
calibration), g the nominal gravity and F the nominal friction (model.h),
and the measurement z = theta from the potentiometer counts. One filter per
joint, not a coupled 2-DOF one: the nominal inertia is diagonal and the
gimbal's coupling torques stay below a millinewton-metre at therapy speeds,
so a 3-state filter per joint loses nothing measurable and keeps the
firmware port to fixed 3x3 arithmetic.

Discretised exactly for the double integrator at step dt:

    F = [[1, dt, dt^2/2M], [0, 1, dt/M], [0, 0, 1]],  B = [dt^2/2M, dt/M, 0]^T
    Q = q_tau * [[dt^5/20M^2, dt^4/8M^2, dt^3/6M], [., dt^3/3M^2, dt^2/2M], [., ., dt]]
        + q_acc * [[dt^3/3, dt^2/2, 0], [dt^2/2, dt, 0], [0, 0, 0]]

``Kf3`` is the lean implementation the 1 kHz loop runs (scalar code, no
numpy) and the twin of the firmware's firmware/core/est_kf.c; ``filterpy_filter``
builds the same filter with filterpy for reference; ``rts_smooth`` is a
fixed-interval smoother that uses the stored predictions, so B u is handled
(filterpy 2.0.0's ``rts_smoother`` predicts with F x alone and is biased for
an input-driven model).

``DirectionalKf`` is the offline filter `rig validate-estimator` and `rig
estimate` hold to the goals: the same F, H and tau_ext random walk, but its
input is the drivetrain's torque in the regime the potentiometer shows
(driving: Kt_out I; back-driven: Kt_out I / (eta eta_back); stuck: the torque
the gear held when the joint stopped, within what it can pass), with a
consider variance for what a stuck gear hides, the pot's bow inverted and the
PWM ripple at the sampling phase taken out, all from the rig-side profile
(docs/device.md). It runs on S lanes at once (joints or Monte-Carlo seeds).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from rig.reference.common import Model, MomentumObserver


@dataclass(frozen=True)
class KfParams:
    m: float  # kg.m^2, nominal inertia of the joint
    dt: float  # s
    r: float  # rad^2, potentiometer measurement variance
    q_tau: float  # (N.m)^2/s, random-walk intensity of tau_ext
    q_acc: float  # (rad/s)^2/s, unmodelled acceleration noise on omega

    def matrices(self) -> tuple[list[list[float]], list[float], list[list[float]]]:
        dt, m = self.dt, self.m
        f = [[1.0, dt, dt * dt / (2 * m)], [0.0, 1.0, dt / m], [0.0, 0.0, 1.0]]
        b = [dt * dt / (2 * m), dt / m, 0.0]
        qt, qa = self.q_tau, self.q_acc
        q = [
            [
                qt * dt**5 / (20 * m * m) + qa * dt**3 / 3,
                qt * dt**4 / (8 * m * m) + qa * dt**2 / 2,
                qt * dt**3 / (6 * m),
            ],
            [0.0, qt * dt**3 / (3 * m * m) + qa * dt, qt * dt**2 / (2 * m)],
            [0.0, 0.0, qt * dt],
        ]
        q[1][0], q[2][0], q[2][1] = q[0][1], q[0][2], q[1][2]
        return f, b, q


class Kf3:
    """A 3-state Kalman filter with a scalar position measurement, in plain floats.

    P is symmetric and kept as its six distinct entries; F has the fixed
    structure above, so predict and update are unrolled (about 2 us a step
    in CPython, against 14 us for the straightforward 3x3 loops).
    """

    __slots__ = (
        "_a",
        "_b0",
        "_b1",
        "_c",
        "_d",
        "_q",
        "nis",
        "p00",
        "p01",
        "p02",
        "p11",
        "p12",
        "p22",
        "r",
        "x0",
        "x1",
        "x2",
    )

    def __init__(
        self,
        params: KfParams,
        x0: tuple[float, float, float] = (0.0, 0.0, 0.0),
        p0: tuple[float, float, float] = (1e-4, 1e-2, 1e-2),
    ) -> None:
        f, b, q = params.matrices()
        self._a, self._c, self._d = f[0][1], f[0][2], f[1][2]
        self._b0, self._b1 = b[0], b[1]
        self._q = (q[0][0], q[0][1], q[0][2], q[1][1], q[1][2], q[2][2])
        self.r = params.r
        self.x0, self.x1, self.x2 = x0
        self.p00, self.p11, self.p22 = p0
        self.p01 = self.p02 = self.p12 = 0.0
        self.nis = 0.0

    @property
    def x(self) -> list[float]:
        return [self.x0, self.x1, self.x2]

    @property
    def p(self) -> list[list[float]]:
        return [
            [self.p00, self.p01, self.p02],
            [self.p01, self.p11, self.p12],
            [self.p02, self.p12, self.p22],
        ]

    def predict(self, u: float) -> None:
        a, c, d = self._a, self._c, self._d
        # x = F x + B u
        self.x0 = self.x0 + a * self.x1 + c * self.x2 + self._b0 * u
        self.x1 = self.x1 + d * self.x2 + self._b1 * u
        # P = F P F' + Q, unrolled for F = [[1, a, c], [0, 1, d], [0, 0, 1]]
        p00, p01, p02, p11, p12, p22 = self.p00, self.p01, self.p02, self.p11, self.p12, self.p22
        r00 = p00 + a * p01 + c * p02
        r01 = p01 + a * p11 + c * p12
        r02 = p02 + a * p12 + c * p22
        r11 = p11 + d * p12
        r12 = p12 + d * p22
        q = self._q
        self.p00 = r00 + a * r01 + c * r02 + q[0]
        self.p01 = r01 + d * r02 + q[1]
        self.p02 = r02 + q[2]
        self.p11 = r11 + d * r12 + q[3]
        self.p12 = r12 + q[4]
        self.p22 = p22 + q[5]

    def update(self, z: float) -> None:
        # y = z - H x, S = H P H' + R, K = P H' / S, P = (I - K H) P   (H = [1, 0, 0])
        p00, p01, p02 = self.p00, self.p01, self.p02
        y = z - self.x0
        s = p00 + self.r
        k0, k1, k2 = p00 / s, p01 / s, p02 / s
        self.x0 += k0 * y
        self.x1 += k1 * y
        self.x2 += k2 * y
        self.p00 = p00 - k0 * p00
        self.p01 = p01 - k0 * p01
        self.p02 = p02 - k0 * p02
        self.p11 -= k1 * p01
        self.p12 -= k1 * p02
        self.p22 -= k2 * p02
        self.nis = y * y / s


def filterpy_filter(
    params: KfParams,
    x0: tuple[float, float, float] = (0.0, 0.0, 0.0),
    p0: tuple[float, float, float] = (1e-4, 1e-2, 1e-2),
) -> Any:
    """The same filter built with filterpy (the reference implementation)."""
    from filterpy.kalman import KalmanFilter

    f, b, q = params.matrices()
    kf = KalmanFilter(dim_x=3, dim_z=1, dim_u=1)
    kf.F = np.array(f)
    kf.B = np.array(b).reshape(3, 1)
    kf.H = np.array([[1.0, 0.0, 0.0]])
    kf.Q = np.array(q)
    kf.R = np.array([[params.r]])
    kf.x = np.array(x0, dtype=float).reshape(3, 1)
    kf.P = np.diag(p0).astype(float)
    return kf


@dataclass
class FilterRun:
    """Per-step outputs of one joint's filter over a sequence."""

    x: np.ndarray  # (n, 3) posterior means
    p: np.ndarray  # (n, 3, 3) posterior covariances
    x_prior: np.ndarray  # (n, 3)
    p_prior: np.ndarray  # (n, 3, 3)
    nis: np.ndarray  # (n,)


def run_filter(
    params: KfParams, z: np.ndarray, u: np.ndarray, x0: tuple[float, float, float] | None = None
) -> FilterRun:
    """Run Kf3 over measurements z and inputs u (u[k] drives the step k -> k+1)."""
    n = len(z)
    kf = Kf3(params, x0 if x0 is not None else (float(z[0]), 0.0, 0.0))
    xs, ps = np.zeros((n, 3)), np.zeros((n, 3, 3))
    xp, pp = np.zeros((n, 3)), np.zeros((n, 3, 3))
    nis = np.zeros(n)
    for k in range(n):
        if k:
            kf.predict(float(u[k - 1]))
        xp[k], pp[k] = kf.x, kf.p
        kf.update(float(z[k]))
        xs[k], ps[k], nis[k] = kf.x, kf.p, kf.nis
    return FilterRun(xs, ps, xp, pp, nis)


def rts_smooth(params: KfParams, run: FilterRun) -> tuple[np.ndarray, np.ndarray]:
    """Fixed-interval (RTS) smoother that uses the stored priors, so B u is carried:

    C_k   = P_k F' (P_{k+1|k})^-1
    x_k^s = x_k + C_k (x_{k+1}^s - x_{k+1|k})
    P_k^s = P_k + C_k (P_{k+1}^s - P_{k+1|k}) C_k'
    """
    f = np.array(params.matrices()[0])
    n = len(run.x)
    xs, ps = run.x.copy(), run.p.copy()
    for k in range(n - 2, -1, -1):
        c = run.p[k] @ f.T @ np.linalg.inv(run.p_prior[k + 1])
        xs[k] = run.x[k] + c @ (xs[k + 1] - run.x_prior[k + 1])
        ps[k] = run.p[k] + c @ (ps[k + 1] - run.p_prior[k + 1]) @ c.T
    return xs, ps


def omega_map(tau_m: np.ndarray, gravity: np.ndarray) -> np.ndarray:
    """[GV2019]'s static current-to-force map Omega(I) in its simplest quasi-static form:
    the joint at rest balances motor, gravity and patient, tau_ext = -(tau_m + g(q))."""
    return np.asarray(-(tau_m + gravity))


def momentum_observer(
    model: Model, k_o: float, q: np.ndarray, dq: np.ndarray, tau_m: np.ndarray, dt: float,
    gravity: Callable[[list[float]], tuple[float, ...]] | None = None,
) -> np.ndarray:
    """The generalized-momentum observer over a sequence of N joints: (n, N). Two joints with
    the model's own gravity: rig/reference/common.py's MomentumObserver; otherwise the same
    arithmetic, joint by joint, with ``gravity`` (DeviceModel.gravity: N torques)."""
    nj = q.shape[1] if q.ndim == 2 else 1
    out = np.zeros((len(q), nj))
    if nj == 2 and gravity is None:
        obs = MomentumObserver(model, k_o)
        for k in range(len(q)):
            out[k] = obs.step(list(q[k]), list(dq[k]), list(tau_m[k]), dt)
        return out
    grav = model.gravity if gravity is None else gravity
    m = model.m
    p0: list[float] | None = None
    integral, r = [0.0] * nj, [0.0] * nj
    for k in range(len(q)):
        qk, dqk, tk = list(q[k]), list(dq[k]), list(tau_m[k])
        if p0 is None:
            p0 = [m[j] * dqk[j] for j in range(nj)]
        else:
            g = grav(qk)
            for j in range(nj):
                integral[j] += (tk[j] + g[j] + r[j]) * dt
                r[j] = k_o * (m[j] * dqk[j] - p0[j] - integral[j])
        out[k] = r
    return out


def default_params(
    m: float,
    dt: float,
    pot_deg_per_count: float,
    noise_rad: float = 7e-4,
    q_tau: float = 0.05,
    q_acc: float = 1.0,
) -> KfParams:
    """Measurement variance from the potentiometer's quantisation (LSB^2/12) and its noise."""
    lsb = math.radians(pot_deg_per_count)
    return KfParams(m=m, dt=dt, r=lsb * lsb / 12 + noise_rad**2, q_tau=q_tau, q_acc=q_acc)


# -- estimation on exactly the firmware's inputs ---------------------------------------


@dataclass
class Inputs:
    """What the firmware received, turned into physical units with its own calibration."""

    theta: np.ndarray  # (n, N) rad, from the potentiometer counts
    current: np.ndarray  # (n, N) A, from the current-sensor counts (a torque drive: its command, N.m)
    dt: float


def inputs_from_counts(adc: np.ndarray, calibration: dict[str, float], dt: float,
                       duty: np.ndarray | None = None) -> Inputs:
    """``adc`` (n, 2N): the N pot counts, then the N current counts. ``duty`` (n, N) gives the
    current's sign when the source is unsigned (the VNH5019's sense pin): the current flows the
    way the bridge drives."""
    nj = adc.shape[1] // 2
    theta = np.zeros((len(adc), nj))
    cur = np.zeros((len(adc), nj))
    for j in range(nj):
        theta[:, j] = np.radians(
            (adc[:, j] - calibration[f"POT{j + 1}_ZERO_COUNTS"]) * calibration[f"POT{j + 1}_DEG_PER_COUNT"]
        )
        cur[:, j] = (adc[:, nj + j] - calibration[f"CUR{j + 1}_ZERO_COUNTS"]) * calibration[
            f"CUR{j + 1}_AMPS_PER_COUNT"
        ]
    if duty is not None:
        cur = cur * np.sign(duty)
    return Inputs(theta, cur, dt)


@dataclass(frozen=True)
class DeviceModel:
    """The firmware's nominal view of the device (calibration + model.h), for its N joints."""

    kt_out: float
    model: Model
    n_joints: int = 2

    def friction(self, j: int, omega: float) -> float:
        return self.model.friction(j, omega)

    def gravity(self, q: list[float]) -> tuple[float, ...]:
        """The nominal gravity torques, as the firmware's model_gravity (firmware/core/model.c)
        has them: the gimbal's g1 = sin q1 (G1_A + G1_B cos q2), g2 = G1_B cos q1 sin q2 on the
        first two joints (a one-joint device: q2 held at 0), none on the others."""
        if self.n_joints == 2:
            return self.model.gravity(q)
        md = self.model
        second = q[1] if self.n_joints > 1 else 0.0
        g = [0.0] * self.n_joints
        g[0] = math.sin(q[0]) * (md.g1a + md.g1b * math.cos(second))
        if self.n_joints > 1:
            g[1] = md.g1b * math.cos(q[0]) * math.sin(second)
        return tuple(g)


def device_model(profile: Any, current_source: str = "phidgets") -> tuple[DeviceModel, dict[str, float]]:
    from sim.urdf import nominal_model
    from virtual_device import VirtualDevice

    cal = VirtualDevice(profile, 1e-3, 0, current_source).firmware_calibration()
    nm = nominal_model(profile)
    n = len(profile.joints)
    md = Model(
        m=tuple(nm[f"MODEL_M{j + 1}"] for j in range(n)),  # type: ignore[arg-type]
        g1a=nm["MODEL_G1_A"],
        g1b=nm["MODEL_G1_B"],
        fric_b=(nm["MODEL_FRIC_B"],) * n,  # type: ignore[arg-type]
        fric_c=(nm["MODEL_FRIC_C"],) * n,  # type: ignore[arg-type]
    )
    return DeviceModel(cal["MOTOR_KT_OUT"], md, n), cal


@dataclass
class Estimates:
    kf: np.ndarray  # (n, N) N.m, the filter's tau_ext
    sigma: np.ndarray  # (n, N) N.m, its standard deviation
    smoothed: np.ndarray  # (n, N) N.m, RTS
    omega_map: np.ndarray  # (n, N) N.m, [GV2019]'s static map
    momentum: np.ndarray  # (n, N) N.m, generalized-momentum observer
    nis: np.ndarray  # (n, N)
    x: np.ndarray  # (n, N, 3) filter posteriors
    p: np.ndarray  # (n, N, 3, 3)
    kf_firmware: np.ndarray | None = None  # (n, N) N.m, the firmware's filter (Kf3, nominal input)
    regime: np.ndarray | None = None  # (n, N) the offline filter's regime (STUCK, DRIVING, BACK_DRIVEN)


def estimate(inp: Inputs, dm: DeviceModel, kf_params: list[KfParams], k_o: float = 50.0,
             tau_m: np.ndarray | None = None) -> Estimates:
    """Run every estimator over one sequence of firmware inputs (N joints: ``inp.theta``'s
    columns). ``tau_m``: the drive torque (n, N), N.m; default Kt_out times the measured current
    (a torque drive's: its commanded torque, which it has instead of a current sensor)."""
    n, nj = inp.theta.shape
    tau_m = dm.kt_out * inp.current if tau_m is None else tau_m
    grav = np.array([dm.gravity(list(q)) for q in inp.theta]).reshape(n, nj)
    kf_out, sig, smooth, nis = np.zeros((n, nj)), np.zeros((n, nj)), np.zeros((n, nj)), np.zeros((n, nj))
    xs, ps = np.zeros((n, nj, 3)), np.zeros((n, nj, 3, 3))
    omega_hat = np.zeros((n, nj))
    for j in range(nj):
        kp = kf_params[j]
        kf = Kf3(kp, (float(inp.theta[0, j]), 0.0, 0.0))
        run = FilterRun(
            np.zeros((n, 3)), np.zeros((n, 3, 3)), np.zeros((n, 3)), np.zeros((n, 3, 3)), np.zeros(n)
        )
        for k in range(n):
            if k:
                u = tau_m[k - 1, j] + grav[k - 1, j] - dm.friction(j, kf.x1)
                kf.predict(u)
            run.x_prior[k], run.p_prior[k] = kf.x, kf.p
            kf.update(float(inp.theta[k, j]))
            run.x[k], run.p[k], run.nis[k] = kf.x, kf.p, kf.nis
        kf_out[:, j] = run.x[:, 2]
        sig[:, j] = np.sqrt(run.p[:, 2, 2])
        smooth[:, j] = rts_smooth(kp, run)[0][:, 2]
        nis[:, j] = run.nis
        xs[:, j], ps[:, j] = run.x, run.p
        omega_hat[:, j] = run.x[:, 1]
    om = omega_map(tau_m, grav)
    mo = momentum_observer(dm.model, k_o, inp.theta, omega_hat, tau_m, inp.dt,
                           None if nj == 2 else dm.gravity)
    return Estimates(kf_out, sig, smooth, om, mo, nis, xs, ps)


def kf_params_for(dm: DeviceModel, cal: dict[str, float], dt: float, q_tau: float = 0.05) -> list[KfParams]:
    return [
        default_params(dm.model.m[j], dt, cal[f"POT{j + 1}_DEG_PER_COUNT"], q_tau=q_tau)
        for j in range(dm.n_joints)
    ]


class OnlineEstimator:
    """The filter run inside the 1 kHz loop on the counts the firmware receives: one Kf3 a joint.

    ``step(adc)`` (the N pot counts, then the N current counts) returns the N interaction-torque
    estimates, then their N standard deviations, in N.m. It is compiled for the device's joint
    count when the estimator is built (straight-line code, as rig/tickpath.py's): the same
    arithmetic, joint by joint, as a loop would do, without the loop on the 1 kHz path."""

    __slots__ = ("_dm", "_kf", "_step", "n_joints")

    def __init__(self, profile: Any, dt: float, current_source: str = "phidgets") -> None:
        # with an unsigned current source the online filter is given |I|: the validation
        # (rig/validate_estimator.py) signs it from the recorded duty instead
        dm, cal = device_model(profile, current_source)
        self._dm = dm
        n = self.n_joints = dm.n_joints
        self._kf = [Kf3(p) for p in kf_params_for(dm, cal, dt)]
        ns: dict[str, Any] = {"sqrt": math.sqrt, "gravity": dm.gravity, "friction": dm.friction,
                              "kt": dm.kt_out, "u": None}
        for j in range(n):
            ns[f"kf{j}"] = self._kf[j]
            ns[f"pz{j}"] = cal[f"POT{j + 1}_ZERO_COUNTS"]
            ns[f"ps{j}"] = math.radians(cal[f"POT{j + 1}_DEG_PER_COUNT"])
            ns[f"cz{j}"], ns[f"cs{j}"] = cal[f"CUR{j + 1}_ZERO_COUNTS"], cal[f"CUR{j + 1}_AMPS_PER_COUNT"]
        js = range(n)
        th = ", ".join(f"th{j}" for j in js)
        lines = [
            "def step(adc):",
            "    global u",
            *(f"    th{j} = (adc[{j}] - pz{j}) * ps{j}" for j in js),
            "    if u is None:",
            *(f"        kf{j}.x0 = th{j}" for j in js),
            "    else:",
            *(f"        kf{j}.predict(u[{j}])" for j in js),
            *(f"    kf{j}.update(th{j})" for j in js),
            f"    g = gravity([{th}])",
            "    u = [" + ", ".join(f"kt * (adc[{n + j}] - cz{j}) * cs{j} + g[{j}] - friction({j}, kf{j}.x1)"
                                for j in js) + "]",
            "    return (" + ", ".join([f"kf{j}.x2" for j in js] + [f"sqrt(kf{j}.p22)" for j in js]) + ")",
        ]
        exec("\n".join(lines) + "\n", ns)
        self._step: Callable[[tuple[int, ...]], tuple[float, ...]] = ns["step"]

    def step(self, adc: tuple[int, ...]) -> tuple[float, ...]:
        """One tick: (tau_ext1..N, sigma1..N) in N.m from the 2N ADC counts."""
        return self._step(adc)


# -- the offline filter: a direction-aware drivetrain input -------------------------------


# The angle's low-pass before the play operator: 50 Hz takes the pot's noise (about 0.6 count
# rms with the quantisation) to 0.23 count, a quarter of the play's half-width, and, with the
# two counts of travel DirectionalKf asks for, keeps a sub-count toggle from reading as motion;
# 20 Hz (8 ms of lag instead of 3) called the force step's slide 15 ms later.
LOWPASS_HZ = 50.0


@dataclass(frozen=True, eq=False)
class Drivetrain:
    """The rig-side model of one joint's gear train and current sensing, from the profile
    (docs/device.md "Gear train", "Friction", "PWM current ripple"); what the offline filter
    takes its input from. The firmware's model is Kt_out * I - F(omega): right only when the
    motor drives the joint and it moves."""

    kt_out: float  # N.m/A, eta * N * kt: the firmware's calibration (driving)
    eta: float  # forward efficiency
    eta_back: float  # back-driving efficiency
    coulomb: float  # N.m, running no-load Coulomb friction at the joint
    stiction_ratio: float  # breakaway / running
    stribeck_velocity: float  # rad/s
    play: float  # rad, half-width of the direction detector: one potentiometer count
    sigma_i: float  # A, white current noise a sample (sensor noise and quantisation)
    ripple_duty: np.ndarray  # duty grid for the ripple tables
    ripple_mean: np.ndarray  # A, the PWM ripple the ADC sees at its sampling phase (synchronous)
    ripple_var: np.ndarray  # A^2, its variance over a random phase (asynchronous)
    lowpass_hz: float = LOWPASS_HZ  # the angle is low-passed before the play operator
    still_time: float = 0.05  # s without a count of travel: the gear is stuck
    min_wait: float = 0.005  # s: the shortest wait for the next count before calling it stuck

    @property
    def stiction(self) -> float:
        return self.coulomb * self.stiction_ratio

    def coulomb_at(self, omega: np.ndarray) -> np.ndarray:
        x = omega / self.stribeck_velocity
        return np.asarray(self.coulomb * (1.0 + (self.stiction_ratio - 1.0) * np.exp(-x * x)))

    def torque_range(self, tau_in: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """What the gear train can pass to a stuck joint for the firmware's Kt_out * I = tau_in
        (T = tau_in / eta into the gears): [eta T, T / eta_back] widened by the stiction."""
        t = tau_in / self.eta
        a, b = self.eta * t, t / self.eta_back
        return np.minimum(a, b) - self.stiction, np.maximum(a, b) + self.stiction


def drivetrain(profile: Any, current_source: str = "phidgets") -> Drivetrain:
    """The Drivetrain of a profile (both joints carry the same gearmotor)."""
    from virtual_device import VirtualDevice
    from virtual_device.motor import MotorParams

    m = MotorParams.from_profile(profile)
    dev = VirtualDevice(profile, 1e-3, 0, current_source)
    cal = dev.firmware_calibration()
    sens = profile.number("current_sensor.sensitivity")
    noise_a = profile.number("current_sensor.noise") / sens
    lsb = cal["CUR1_AMPS_PER_COUNT"]
    duty = np.linspace(-1.0, 1.0, 801)
    supply = dev.joints[0].bridge.supply
    synchronous = str(profile["adc.pwm_trigger"]) != "asynchronous"
    mean = np.array([dev.ripple(d * supply, dev.pwm_phase) for d in duty])
    phases = np.linspace(0.0, 1.0, 64, endpoint=False)
    var = np.array([float(np.mean([dev.ripple(d * supply, ph) ** 2 for ph in phases])) for d in duty])
    if synchronous:
        var = np.zeros_like(var)
    else:
        mean = np.zeros_like(mean)
    return Drivetrain(
        kt_out=cal["MOTOR_KT_OUT"], eta=m.efficiency, eta_back=m.efficiency_back, coulomb=m.coulomb_out,
        stiction_ratio=m.stiction_ratio, stribeck_velocity=m.stribeck_velocity,
        play=math.radians(cal["POT1_DEG_PER_COUNT"]), sigma_i=math.sqrt(noise_a**2 + lsb**2 / 12.0),
        ripple_duty=duty, ripple_mean=mean, ripple_var=var,
    )


def pot_angles(counts: np.ndarray, profile: Any) -> np.ndarray:
    """Joint angles (rad) from potentiometer counts through the profile's pot model, its bow
    nonlinearity inverted (virtual_device/sensors.py Potentiometer: V = vref (x + 4 nl x (1 - x)),
    x = (deg + centre) / travel). The firmware's linear calibration reads 0.05 deg low at 20 deg,
    more than the pot's noise; the rig knows the bow from the profile."""
    from virtual_device.sensors import PotParams

    pp = PotParams.from_profile(profile)
    bits = int(profile.number("adc.bits", positive=True))
    v = np.asarray(counts, dtype=float) / (1 << bits)  # V / vref
    nl = pp.nonlinearity
    if nl == 0.0:
        x = v
    else:
        b = 1.0 + 4.0 * nl
        x = (b - np.sqrt(np.maximum(b * b - 16.0 * nl * v, 0.0))) / (8.0 * nl)
    return np.asarray(np.radians(x * pp.travel - pp.centre))


@dataclass
class DirectionalRun:
    """Per-step outputs of the offline filter over S lanes (joints or Monte-Carlo seeds)."""

    x: np.ndarray  # (n, S, 3) posterior means
    p: np.ndarray  # (n, S, 3, 3) posterior covariances (what the filter's Kalman gain used)
    x_prior: np.ndarray  # (n, S, 3)
    p_prior: np.ndarray  # (n, S, 3, 3)
    nis: np.ndarray  # (n, S)
    consider: np.ndarray  # (n, S) N^2.m^2: the stuck gear's torque variance, carried on tau_ext
    regime: np.ndarray  # (n, S) int: 0 stuck, 1 driving, 2 back-driven
    mode_probability: np.ndarray | None = None  # (n, S, r): the IMM's mode probabilities

    @property
    def tau(self) -> np.ndarray:
        return self.x[:, :, 2]

    @property
    def sigma(self) -> np.ndarray:
        """Standard deviation of tau_ext: the filter's plus the stuck gear's."""
        return np.asarray(np.sqrt(self.p[:, :, 2, 2] + self.consider))

    def covariance(self) -> np.ndarray:
        """(n, S, 3, 3): the error covariance of [theta, omega, tau_ext] as reported."""
        c = self.p.copy()
        c[:, :, 2, 2] += self.consider
        return c


STUCK, DRIVING, BACK_DRIVEN = 0, 1, 2


class DirectionalKf:
    """The 3-state filter of Kf3 on S lanes at once, with the drivetrain's torque as its input.

    Regime, from the potentiometer alone: the angle low-passed at ``lowpass_hz`` feeds a play
    operator of half-width one count; the direction it last moved in is the joint's direction
    of motion d, and the joint counts as stuck ``still_time`` after the play output last
    moved. With tau_in = Kt_out * I (the firmware's calibration, the ripple at the sampling
    phase taken out) and T = tau_in / eta the torque into the gears (docs/device.md):

    - driving (tau_in along d):      D = tau_in                   - c(omega) d
    - back-driven (tau_in against d): D = tau_in / (eta eta_back) - c(omega) d
    - stuck: the gear passes any D in [eta T - c_s, T / eta_back + c_s]; it holds the value it
      had when the joint stopped (the load has not changed unless the patient changed it),
      clipped to that range as the controller's torque moves its edges.

    While stuck the position says nothing about how the patient's torque changes: tau_ext
    and the gear's held torque are seen only as their sum. The filter carries that as a
    consider variance on tau_ext (Schmidt's consider filter; Simon 2006, Optimal State
    Estimation, Sec. 7.4): it grows as tau_ext's own random walk, q_tau per second, capped
    by the variance of a uniform torque over the range, and passes into P when the joint
    moves again (its error becomes the filter's). At that breakaway omega's variance gains
    (h / dt_step)^2, a count h over the last step's interval: the joint broke away before the
    pot showed two counts, while the stuck filter held omega = 0. The white input noise is the current
    sensor's through the regime's gain (1, 1/(eta eta_back), 0 stuck) plus ``q_model``.
    """

    def __init__(self, params: list[KfParams], drive: Drivetrain, theta0: np.ndarray,
                 hold0: np.ndarray, q_model: float, walk_while_stuck: bool = False) -> None:
        # the state's entries are (S,) arrays: x0, x1, x2, p00 ... p22, consider, hold
        s = len(params)
        self.s = s
        self.drive = drive
        self.dt = params[0].dt
        m = np.array([p.m for p in params])
        self.m = m
        dt = self.dt
        self.a, self.c, self.d = dt, dt * dt / (2 * m), dt / m
        self.b0, self.b1 = dt * dt / (2 * m), dt / m
        qt = np.array([p.q_tau for p in params])
        self.q_tau = qt
        self.qt = (qt * dt**5 / (20 * m * m), qt * dt**4 / (8 * m * m), qt * dt**3 / (6 * m),
                   qt * dt**3 / (3 * m * m), qt * dt**2 / (2 * m), qt * dt)
        self.qa = (dt**3 / 3, dt**2 / 2, dt)  # times q_acc: entries 00, 01, 11
        self.q_model = q_model
        self.q_stuck = qt * Q_STUCK_SCALE
        self.r = np.array([p.r for p in params])
        self.x0, self.x1, self.x2 = np.array(theta0, dtype=float), np.zeros(s), np.zeros(s)
        self.p00, self.p11, self.p22 = np.full(s, 1e-4), np.full(s, 1e-2), np.full(s, 1e-2)
        self.p01, self.p02, self.p12 = np.zeros(s), np.zeros(s), np.zeros(s)
        self.nis = np.zeros(s)
        self.lp = np.array(theta0, dtype=float)
        self.play_out = self.lp.copy()
        self.direction = np.zeros(s)
        self.still = np.full(s, drive.still_time)  # s since the play output last moved
        self.hold = np.array(hold0, dtype=float)  # the stuck gear's torque
        self.consider = np.zeros(s)
        self.regime = np.zeros(s, dtype=int)
        self.q_acc = np.full(s, q_model)
        self.tau_walk = np.ones(s)  # 1 where tau_ext's random walk enters P; 0 where the consider has it
        self.walk_while_stuck = walk_while_stuck  # the filter before the IMM: the walk in P while stuck too
        self.alpha = 1.0 - math.exp(-2.0 * math.pi * drive.lowpass_hz * dt)
        self.lp_gain = math.sqrt(self.alpha / (2.0 - self.alpha))  # the low-pass's white-noise gain
        self.tau_lp = np.zeros(s)
        self.moves = np.zeros(s, dtype=int)
        self.anchor = self.play_out.copy()
        self.interval = np.full(s, drive.still_time)
        self.gap = np.full(s, drive.still_time)

    def predict(self, u: np.ndarray) -> None:
        a, c, d = self.a, self.c, self.d
        self.x0 = self.x0 + a * self.x1 + c * self.x2 + self.b0 * u
        self.x1 = self.x1 + d * self.x2 + self.b1 * u
        p00, p01, p02, p11, p12, p22 = self.p00, self.p01, self.p02, self.p11, self.p12, self.p22
        r00 = p00 + a * p01 + c * p02
        r01 = p01 + a * p11 + c * p12
        r02 = p02 + a * p12 + c * p22
        r11 = p11 + d * p12
        r12 = p12 + d * p22
        qa, qacc = self.qa, self.q_acc
        w = self.tau_walk
        qt = [w * q for q in self.qt]
        self.p00 = r00 + a * r01 + c * r02 + qt[0] + qacc * qa[0]
        self.p01 = r01 + d * r02 + qt[1] + qacc * qa[1]
        self.p02 = r02 + qt[2]
        self.p11 = r11 + d * r12 + qt[3] + qacc * qa[2]
        self.p12 = r12 + qt[4]
        self.p22 = p22 + qt[5]

    def update(self, z: np.ndarray) -> None:
        p00, p01, p02 = self.p00, self.p01, self.p02
        y = z - self.x0
        s = p00 + self.r
        k0, k1, k2 = p00 / s, p01 / s, p02 / s
        self.x0 = self.x0 + k0 * y
        self.x1 = self.x1 + k1 * y
        self.x2 = self.x2 + k2 * y
        self.p00 = p00 - k0 * p00
        self.p01 = p01 - k0 * p01
        self.p02 = p02 - k0 * p02
        self.p11 = self.p11 - k1 * p01
        self.p12 = self.p12 - k1 * p02
        self.p22 = self.p22 - k2 * p02
        self.nis = y * y / s

    def drive_torque(self, z: np.ndarray, current: np.ndarray, duty: np.ndarray) -> np.ndarray:
        """After the update at this tick: the regime and the drivetrain's torque D for the step
        to the next tick (``duty`` is the one the current was sampled under)."""
        dr = self.drive
        self.lp = self.lp + self.alpha * (z - self.lp)
        h = dr.play
        up, down = self.lp > self.play_out + h, self.lp < self.play_out - h
        self.play_out = np.where(up, self.lp - h, np.where(down, self.lp + h, self.play_out))
        # a step is a full count of the play output's travel (sub-count wander of the filtered
        # quantiser at the play's edge is not one)
        travel = self.play_out - self.anchor
        step = np.where(travel >= h, 1.0, np.where(travel <= -h, -1.0, 0.0))
        self.anchor = self.anchor + step * h
        stepped = step != 0.0
        # counts travelled in one direction since the gear last stuck; a reversal starts anew
        self.moves = np.where(stepped, np.where(step == self.direction, self.moves + 1, 1), self.moves)
        self.direction = np.where(stepped, step, self.direction)
        # the step interval, averaged over the last few steps (the noise jitters each one)
        self.interval = np.where(stepped, 0.5 * self.interval + 0.5 * np.minimum(self.still, dr.still_time),
                                 self.interval)
        self.gap = np.where(stepped, self.still + self.dt, self.gap)  # s: the last step's interval
        self.still = np.where(stepped, 0.0, self.still + self.dt)
        # sliding: two counts of travel in one direction (one count alone is the quantiser
        # toggling under a sub-count motion, e.g. a tremor), the last one no longer ago than
        # four step intervals at the speed it had, nor than still_time
        wait = np.clip(4.0 * self.interval, dr.min_wait, dr.still_time)
        moving = (self.still < wait) & (self.moves >= 2)
        self.moves = np.where(self.still < wait, self.moves, 0)
        # stuck: the play operator is re-centred, so it takes a full count of travel (not the
        # low-passed noise at its edge) to call the joint moving again
        stopped = ~moving & (self.regime != STUCK)
        self.play_out = np.where(stopped, self.lp, self.play_out)
        self.anchor = np.where(stopped, self.play_out, self.anchor)
        i = current - np.interp(duty, dr.ripple_duty, dr.ripple_mean)
        tau_in = dr.kt_out * i
        back = tau_in * self.direction < 0.0
        gain = np.where(back, 1.0 / (dr.eta * dr.eta_back), 1.0)
        moved = gain * tau_in - dr.coulomb_at(self.x1) * self.direction
        # the range the stuck gear can pass, from the current low-passed as the angle is, widened
        # by twice its noise there, so that the noise does not ratchet the held torque
        self.tau_lp = self.tau_lp + self.alpha * (tau_in - self.tau_lp)
        lo, hi = dr.torque_range(self.tau_lp)
        margin = 2.0 * dr.kt_out * dr.sigma_i * self.lp_gain / (dr.eta * dr.eta_back)
        held = np.clip(self.hold, lo - margin, hi + margin)
        # the joint moves again: the stuck gear's uncertainty becomes the filter's
        breakaway = moving & (self.regime == STUCK)
        self.p22 = np.where(breakaway, self.p22 + self.consider, self.p22)
        # and the joint broke away before the pot showed two counts: while stuck the filter held
        # omega = 0, but it moves at about a count over the last step's interval (not in the
        # filter before the IMM, walk_while_stuck, which the document keeps as it was)
        if not self.walk_while_stuck:
            w = h / self.gap
            self.p11 = np.where(breakaway, self.p11 + w * w, self.p11)
        self.consider = np.where(moving, 0.0,
                                 np.minimum(self.consider + self.q_stuck * self.dt, (hi - lo) ** 2 / 12.0))
        self.hold = np.where(moving, moved, held)
        self.regime = np.where(moving, np.where(back, BACK_DRIVEN, DRIVING), STUCK)
        var_i = dr.sigma_i**2 + np.interp(duty, dr.ripple_duty, dr.ripple_var)
        g = np.where(moving, gain, 0.0) * dr.kt_out
        self.q_acc = self.q_model + g * g * var_i / (self.m * self.m) * self.dt
        # while stuck, tau_ext's random walk is the consider variance's alone: entering P as well
        # would count it twice and, through omega' = (u + tau_ext) / M, have the held joint
        # accelerate with the patient's torque, which the gear takes instead
        self.tau_walk = np.where(moving | self.walk_while_stuck, 1.0, 0.0)
        return np.asarray(self.hold)


@dataclass(frozen=True)
class Mode:
    """One model of the patient's torque in the IMM: tau_ext a random walk of ``q_tau``
    ((N.m)^2/s), held for ``sojourn`` seconds on average before the patient switches."""

    q_tau: float
    sojourn: float


# The patient's torque is smooth most of the time and changes fast now and then (a push's onset,
# a step). One random walk cannot be both: fast enough for the step, it is pessimistic on a smooth
# push; slow enough for the push, it follows a step late. Two modes (Bar-Shalom, Li, Kirubarajan
# 2001, Sec. 11.6, the IMM estimator), with the process noise of each from the guideline of Sec.
# 6.3.3 (the standard deviation of the increment over a tick between half and all of its largest
# value):
# - smooth: the matrix's fastest push rises at up to 1.45 N.m/s (rig validate-estimator's q_tau
#   section measures it); half of it a tick, the lower end: q = (0.5 * 1.45)^2 * 1e-3 = 5.3e-4;
# - fast: a step of 0.1 N.m (1 N at the head, 11 cm above q1) taken within the 50 ms rise of the
#   goal: q = 0.1^2 / 0.05 = 0.2.
# Sojourns (Sec. 11.6.7: p_ii = 1 - dt / sojourn): [E] a change of the patient's torque every
# 10 s (one onset a run in the matrix's 16 s runs), lasting about the 50 ms rise.
IMM_MODES = (Mode(q_tau=5.3e-4, sojourn=10.0), Mode(q_tau=0.2, sojourn=0.05))

_PIDX = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))
_PNAMES = ("p00", "p01", "p02", "p11", "p12", "p22")


def _transition(modes: tuple[Mode, ...], dt: float) -> np.ndarray:
    """pi[i, j]: the probability of mode j at the next tick given mode i now."""
    r = len(modes)
    pi = np.zeros((r, r))
    for i, m in enumerate(modes):
        if m.sojourn <= dt:
            raise ValueError(f"Mode.sojourn = {m.sojourn} s: it must exceed the tick ({dt} s)")
        stay = 1.0 - dt / m.sojourn
        pi[i] = (1.0 - stay) / (r - 1) if r > 1 else 0.0
        pi[i, i] = stay if r > 1 else 1.0
    return pi


def run_directional(params: list[KfParams], drive: Drivetrain, z: np.ndarray, current: np.ndarray,
                    duty: np.ndarray, grav: np.ndarray, q_model: float | None = None,
                    modes: tuple[Mode, ...] | None = IMM_MODES,
                    walk_while_stuck: bool = False) -> DirectionalRun:
    """The offline filter over (n, S) arrays: potentiometer angle z (rad), current (A, the
    firmware's calibration), the duty in effect when each current was sampled, and the
    nominal gravity torque at z. Starts at rest with no interaction: the gear holds -g.

    With ``modes`` (the default IMM_MODES) it is the IMM of Bar-Shalom et al. (2001, Sec.
    11.6.6) over DirectionalKf models that differ in tau_ext's random walk: each tick the
    models' estimates (and their consider variances and held torques) are mixed, each is
    predicted and updated, the mode probabilities are updated with the innovations'
    likelihoods, and the output is their moment-matched combination. ``modes=None`` is the
    single filter with the q_tau of ``params``; ``walk_while_stuck`` keeps tau_ext's random walk
    in P while the gear is stuck as well as in the consider variance (the filter before the
    IMM, and the track the RTS smoother runs back over). ``nis`` is the combined innovation's (the
    mixture's mean and variance)."""
    n, s = z.shape
    qm = Q_MODEL if q_model is None else q_model
    if modes is None:
        modes = (Mode(params[0].q_tau, math.inf),)
        lanes = list(params)
    else:
        lanes = [KfParams(p.m, p.dt, p.r, md.q_tau, p.q_acc) for md in modes for p in params]
    r = len(modes)
    dt = params[0].dt
    pi = _transition(modes, dt) if r > 1 else np.ones((1, 1))
    # stationary mode probabilities to start with
    mu = np.tile((np.linalg.matrix_power(pi.T, 1 << 20) @ np.full(r, 1.0 / r))[:, None], (1, s))

    def rep(a: np.ndarray) -> np.ndarray:
        return np.tile(a, r)

    kf = DirectionalKf(lanes, drive, rep(z[0]), -rep(grav[0]), qm, walk_while_stuck)
    out = DirectionalRun(np.zeros((n, s, 3)), np.zeros((n, s, 3, 3)), np.zeros((n, s, 3)),
                         np.zeros((n, s, 3, 3)), np.zeros((n, s)), np.zeros((n, s)),
                         np.zeros((n, s), dtype=int))
    out.mode_probability = np.zeros((n, s, r))
    u = np.zeros(r * s)
    for k in range(n):
        c = mu
        if k:
            if r > 1:
                c = pi.T @ mu  # predicted mode probabilities
                w = pi[:, :, None] * mu[:, None, :] / c[None, :, :]  # w[i, j] = mu_{i|j}
                _mix(kf, w, r, s)
                u = kf.hold + rep(grav[k - 1])
            kf.predict(u)
        xp, pp = _moments(kf, c, r, s)
        out.x_prior[k], out.p_prior[k] = xp, pp
        zk = rep(z[k])
        y = zk - kf.x0
        sv = kf.p00 + kf.r
        # the combined innovation: the mixture of the models' predicted measurements
        out.nis[k] = (z[k] - xp[:, 0]) ** 2 / (pp[:, 0, 0] + kf.r[:s]) if r > 1 else y * y / sv
        kf.update(zk)
        if r > 1:
            lik = (np.exp(-0.5 * y * y / sv) / np.sqrt(2.0 * math.pi * sv)).reshape(r, s)
            mu = c * lik
            tot = mu.sum(axis=0, keepdims=True)
            mu = np.where(tot > 0.0, mu / np.where(tot > 0.0, tot, 1.0), c)
        hold = kf.drive_torque(zk, rep(current[k]), rep(duty[k]))
        u = hold + rep(grav[k])
        out.x[k], out.p[k] = _moments(kf, mu, r, s)  # after the consider passed into P22, if it did
        out.consider[k] = np.einsum("js,js->s", mu, kf.consider.reshape(r, s))
        out.regime[k] = kf.regime[:s]
        out.mode_probability[k] = mu.T
    return out


def _mix(kf: DirectionalKf, w: np.ndarray, r: int, s: int) -> None:
    """IMM mixing in place: model j starts from sum_i w[i, j] (x_i, P_i + spread, consider_i, hold_i)."""
    x = np.stack([kf.x0.reshape(r, s), kf.x1.reshape(r, s), kf.x2.reshape(r, s)])  # (3, r, s)
    xm = np.einsum("ijs,ais->ajs", w, x)
    for f, (a, b) in enumerate(_PIDX):
        p = getattr(kf, _PNAMES[f]).reshape(r, s)
        spread = (x[a][:, None, :] - xm[a][None]) * (x[b][:, None, :] - xm[b][None])  # (i, j, s)
        setattr(kf, _PNAMES[f], np.einsum("ijs,ijs->js", w, p[:, None, :] + spread).reshape(-1))
    kf.x0, kf.x1, kf.x2 = (xm[a].reshape(-1) for a in range(3))
    kf.consider = np.einsum("ijs,is->js", w, kf.consider.reshape(r, s)).reshape(-1)
    kf.hold = np.einsum("ijs,is->js", w, kf.hold.reshape(r, s)).reshape(-1)


def _moments(kf: DirectionalKf, mu: np.ndarray, r: int, s: int) -> tuple[np.ndarray, np.ndarray]:
    """(S, 3) mean and (S, 3, 3) covariance of the models' mixture with weights mu (r, S)."""
    x = np.stack([kf.x0.reshape(r, s), kf.x1.reshape(r, s), kf.x2.reshape(r, s)])  # (3, r, s)
    xc = np.einsum("js,ajs->as", mu, x)
    pc = np.zeros((s, 3, 3))
    for f, (a, b) in enumerate(_PIDX):
        p = getattr(kf, _PNAMES[f]).reshape(r, s)
        v = np.einsum("js,js->s", mu, p + (x[a] - xc[a]) * (x[b] - xc[b]))
        pc[:, a, b] = v
        pc[:, b, a] = v
    return xc.T, pc


def _pmat(kf: DirectionalKf) -> np.ndarray:
    return np.stack([np.stack([kf.p00, kf.p01, kf.p02], axis=1),
                     np.stack([kf.p01, kf.p11, kf.p12], axis=1),
                     np.stack([kf.p02, kf.p12, kf.p22], axis=1)], axis=1)


def offline_params(profile: Any, dm: DeviceModel, cal: dict[str, float], dt: float,
                   q_tau: float = 0.05) -> list[KfParams]:
    """The offline filter's KfParams: R from the profile's potentiometer noise (not the firmware
    filter's rounded 0.7 mrad) and quantisation, q_acc = Q_MODEL (the regime's current noise is
    added a step by DirectionalKf)."""
    vref, bits = profile.number("adc.vref", positive=True), int(profile.number("adc.bits", positive=True))
    out = []
    for j in range(dm.n_joints):
        per = cal[f"POT{j + 1}_DEG_PER_COUNT"]
        noise = math.radians(profile.number("potentiometer.noise") / (vref / (1 << bits)) * per)
        out.append(default_params(dm.model.m[j], dt, per, noise_rad=noise, q_tau=q_tau, q_acc=Q_MODEL))
    return out


Q_STUCK_SCALE = 1.0  # the consider variance grows at this times q_tau while the gear is stuck
Q_TAU = 0.01  # (N.m)^2/s: the offline filter's random walk of tau_ext (100 mN.m in a second)
Q_MODEL = 0.05  # (rad/s)^2/s: white acceleration noise for what the drivetrain model still lacks


def duty_in_effect(duty: np.ndarray) -> np.ndarray:
    """The duty each tick's current was sampled under: the one commanded the tick before."""
    return np.concatenate([np.zeros((1, *duty.shape[1:])), duty[:-1]])


def estimate_run(adc: np.ndarray, duty: np.ndarray, profile: Any, current_source: str, dt: float,
                 k_o: float = 50.0, q_tau: float = Q_TAU,
                 modes: tuple[Mode, ...] | None = IMM_MODES) -> Estimates:
    """Every estimator over one run's firmware inputs (a pwm device of N joints): ``adc`` (n, 2N)
    counts, ``duty`` (n, N) the firmware's commands. ``kf`` is the offline filter (the IMM of
    DirectionalKf models,
    or with ``modes=None`` one DirectionalKf of ``q_tau``), ``kf_firmware`` the firmware's
    filter on the nominal input; the baselines run on the firmware's inputs. ``smoothed`` is
    the RTS smoother of the single filter of ``q_tau`` (an IMM's combined output is no
    linear-Gaussian track for RTS to run back over)."""
    dm, cal = device_model(profile, current_source)
    signed = duty if current_source == "vnh5019" else None
    inp = inputs_from_counts(adc.astype(float), cal, dt, signed)
    fw = estimate(inp, dm, kf_params_for(dm, cal, dt), k_o)
    nj = dm.n_joints
    theta = np.stack([pot_angles(adc[:, j], profile) for j in range(nj)], axis=1)
    grav = np.array([dm.gravity(list(row)) for row in theta]).reshape(len(theta), nj)
    params = offline_params(profile, dm, cal, dt, q_tau)
    drive = drivetrain(profile, current_source)
    # the smoother runs back over the single filter that keeps tau_ext's random walk in P while
    # stuck: without it P says nothing of how the torque may have changed under the held gear
    single = run_directional(params, drive, theta, inp.current, duty_in_effect(duty), grav, modes=None,
                             walk_while_stuck=True)
    run = single if modes is None else run_directional(params, drive, theta, inp.current,
                                                       duty_in_effect(duty), grav, modes=modes)
    smooth = np.zeros((len(theta), nj))
    for j in range(nj):
        lane = FilterRun(single.x[:, j], single.p[:, j], single.x_prior[:, j], single.p_prior[:, j],
                         single.nis[:, j])
        smooth[:, j] = rts_smooth(params[j], lane)[0][:, 2]
    return Estimates(run.tau, run.sigma, smooth, fw.omega_map, fw.momentum, run.nis, run.x,
                     run.covariance(), kf_firmware=fw.kf, regime=run.regime)


# -- the torque class: a drive in torque mode, no current sensor -------------------------------


def torque_commands(dac: np.ndarray, calibration: dict[str, float]) -> np.ndarray:
    """(n, N) N.m: each torque drive's commanded joint torque from its D/A counts, as the firmware
    computes the counts (docs/protocol.md "Torque drives"), inverted: (counts - DAC_ZERO_COUNTS)
    DAC_VOLTS_PER_COUNT TQ{j}_NM_PER_VOLT."""
    dac = np.asarray(dac, dtype=float)
    out = np.zeros(dac.shape)
    volts = calibration["DAC_VOLTS_PER_COUNT"]
    for j in range(dac.shape[1]):
        out[:, j] = ((dac[:, j] - calibration["DAC_ZERO_COUNTS"]) * volts
                     * calibration[f"TQ{j + 1}_NM_PER_VOLT"])
    return out


def torque_device_masses(profile: Any, q0: list[float], dt: float) -> list[float]:
    """The firmware's MODEL_M{j} of an all-torque device at the starting pose ``q0`` (rad): the
    diagonal of the plant's mass matrix there, as the loop sends it (rig/loop.py torque_model)."""
    from rig.loop import torque_model
    from sim.exoskeleton import ExoskeletonPlant

    plant = ExoskeletonPlant(profile, dt)
    try:
        model = torque_model(profile, plant, q0)
    finally:
        plant.close()
    return [model[f"MODEL_M{j + 1}"] for j in range(len(profile.joints))]


def estimate_torque_run(adc: np.ndarray, dac: np.ndarray, profile: Any, dt: float, masses: list[float],
                        k_o: float = 50.0, cmd_tick: np.ndarray | None = None) -> Estimates:
    """Every estimator over a run of an all-torque device (the exoskeleton): ``adc`` the SENSOR's
    counts (the N pots first; the F/T channels and the dead-man after them are not used),
    ``dac`` (n, N) the D/A counts commanded, ``masses`` the firmware's MODEL_M{j}; ``cmd_tick``
    the record's (-1 before the first command: the drives at 0 V, whatever ``dac`` holds).

    A torque drive has no current sensor: every estimator's drive torque is the commanded one
    (:func:`torque_commands`, the command in force over the tick before, as the firmware's own
    filter has it: fw.c takes the command for a torque drive), with the firmware's nominal model
    of such a device (rig/loop.py torque_model: the springs balance the arm, no gravity or
    friction model). The filter is the firmware's 3-state filter (Kf3, kf_params_for's noise from
    the pot's quantisation): ``kf`` and ``kf_firmware`` are the same; the pwm class's offline
    filter models a gear train back-driven through a current sensor, which a torque drive does
    not have."""
    from virtual_device.torque_device import TorqueDevice

    nj = len(profile.joints)
    cal = TorqueDevice(profile, dt, 0).firmware_calibration()
    adc = np.asarray(adc, dtype=float)
    theta = np.zeros((len(adc), nj))
    for j in range(nj):
        theta[:, j] = np.radians((adc[:, j] - cal[f"POT{j + 1}_ZERO_COUNTS"])
                                 * cal[f"POT{j + 1}_DEG_PER_COUNT"])
    dac = np.array(dac, dtype=float)[:, :nj]
    if cmd_tick is not None:
        dac[np.asarray(cmd_tick) < 0] = cal["DAC_ZERO_COUNTS"]
    tau = torque_commands(dac, cal)
    md = Model(m=tuple(masses), g1a=0.0, g1b=0.0, fric_b=(0.0,) * nj, fric_c=(0.0,) * nj)  # type: ignore[arg-type]
    dm = DeviceModel(0.0, md, nj)
    params = [default_params(masses[j], dt, cal[f"POT{j + 1}_DEG_PER_COUNT"]) for j in range(nj)]
    est = estimate(Inputs(theta, tau, dt), dm, params, k_o, tau_m=tau)
    est.kf_firmware = est.kf
    return est

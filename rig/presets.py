"""Named controller presets: gains tuned for this plant, and the papers' values.

Each preset is a set of firmware PARAMs (names from the catalogue's
PARAM.param_id table). The papers' gains are in the papers' unstated units
and are kept for reference (`preset = "paper"`); on this plant, whose
motors give 0.29 N.m, most of them saturate the actuators (docs/tracking.md,
docs/reproduction.md). The tuned values are what `rig reproduce` reports.
"""

from __future__ import annotations

from collections.abc import Collection

CONTROLLERS = ("PID", "SMC", "ASMC", "FSMC")
#: controllers whose gains and weighting travel in TELEM_GAIN / TELEM_IMP
TELEMETRY_LEVEL = {"PID": 0, "SMC": 0, "ASMC": 1, "FSMC": 1}


def _pair(prefix: str, v1: float, v2: float, sep: str = "") -> dict[str, float]:
    return {f"{prefix}{sep}1": v1, f"{prefix}{sep}2": v2}


PRESETS: dict[str, dict[str, dict[str, float]]] = {
    "PID": {
        # [GV2019] eq. 49-50, tuned here (N.m/rad, N.m/(rad.s), N.m.s/rad): docs/tracking.md
        "tuned": {**_pair("KP", 4.0, 4.0), **_pair("KI", 20.0, 20.0), **_pair("KD", 0.08, 0.08),
                  "SPEED_FILTER_HZ": 25.0},
        # [GV2019] Section 5: Kp = 50, Kd = 2, Ki = 0.5
        "paper": {**_pair("KP", 50.0, 50.0), **_pair("KI", 0.5, 0.5), **_pair("KD", 2.0, 2.0)},
        # [FSMC-exo] eq. 21 comparison: P = 8.5, I = 3.8, D = 1.2
        "fsmc_exo": {**_pair("KP", 8.5, 8.5), **_pair("KI", 3.8, 3.8), **_pair("KD", 1.2, 1.2)},
    },
    "SMC": {
        # [GV2019] eq. 51-52: tau = -K sign(delta + H delta_dot)
        "tuned": {**_pair("SMC_K", 0.12, 0.12), **_pair("SMC_H", 0.03, 0.03)},
        "paper": {**_pair("SMC_K", 40.0, 40.0), **_pair("SMC_H", 0.01, 0.01)},
    },
    "ASMC": {
        # [GV2019] eq. 19-24, gains in rad/s; IMP_* are eq. 5-7 with f in N.m.
        # IMP_R sits above what the momentum observer's f_hat holds with no patient: it has no
        # friction model, so the drivetrain's unmodelled losses while moving (the Coulomb
        # 35 mN.m plus the gear's load-dependent losses, up to 0.08 N.m on q1 and 0.05 on q2 at
        # the 0.5 rad/s of gv2019_fig5_therapy: |f_hat| 0.13 at the 99th percentile) read as
        # interaction. R = 0.1 let that friction drive w to 0 during the therapy (RMS 0.44 deg)
        # and after a release (w 0.50); R >= 0.115 is needed there. R is also the torque at which
        # the orthosis yields, so a gradual push ends at about 1.5 R once the patient's push has
        # fully risen against the held position (patient_push_gradual: 0.184-0.187 N.m at
        # R = 0.12, limit 0.2; up to 0.199 at 0.125). R = 0.12 and c = 3000 (the band 0.117-0.125 N.m
        # from w = 0.95 to 0.05) sit in the middle: campaigns/asmc_tuning.toml, docs/campaigns.md
        "tuned": {
            **_pair("ASMC_H", 0.02, 0.02), **_pair("ASMC_KTR0_", 4.0, 4.0), **_pair("ASMC_KC0_", 4.0, 4.0),
            "ASMC_KPLUS": 10.0, "ASMC_MU": 2.5, **_pair("ASMC_ADAPT_M", 10.0, 10.0),
            "ASMC_GAMMA0": 2.5, "ASMC_GAMMA1": 4.2, "ASMC_ALPHA": 0.3, "ASMC_LAMBDA": 0.2,
            "ASMC_EPS": 0.05, "ASMC_EPS_S": 0.005, "ASMC_RATIO_TAU": 0.05,
            "IMP_R": 0.12, "IMP_B": 3.0, "IMP_C": 3000.0, "IMP_KR": 2.0, "IMP_KY": 5.0,
            "SPEED_FILTER_HZ": 10.0, "STA_L": 300.0,
        },
        # at the paper board's 10 ms period the 1 ms boundary layer is unstable
        # (K dt / eps_s = 8): a wider layer and a longer surface
        "tuned_10ms": {},
        # [GV2019] eq. 53 (simulation): K_tr(0) = diag(50, 55), K_c(0) = diag(20, 25), M = diag(45, 20),
        # eps = 0.05, lambda = 0.2, gamma0 = 2.5, gamma1 = 4.2; Fig. 2: R = 2.2, b = 3, c = 2
        "paper": {
            **_pair("ASMC_KTR0_", 50.0, 55.0), **_pair("ASMC_KC0_", 20.0, 25.0),
            **_pair("ASMC_ADAPT_M", 45.0, 20.0), "ASMC_EPS": 0.05, "ASMC_LAMBDA": 0.2,
            "ASMC_GAMMA0": 2.5, "ASMC_GAMMA1": 4.2, "IMP_R": 2.2, "IMP_B": 3.0, "IMP_C": 2.0,
        },
        # [GV2019] eq. 54 (experiment, 0.01 s)
        "paper_experiment": {
            **_pair("ASMC_KTR0_", 15.0, 25.0), **_pair("ASMC_KC0_", 12.0, 9.0),
            **_pair("ASMC_ADAPT_M", 12.0, 12.0), "ASMC_EPS": 0.05, "ASMC_LAMBDA": 0.2,
            "ASMC_GAMMA0": 2.5, "ASMC_GAMMA1": 2.2, "IMP_R": 2.2, "IMP_B": 3.0, "IMP_C": 2.0,
        },
    },
    "FSMC": {
        # [FSMC-exo] eq. 6-20: kp = 4.2, ki = 2.4, kd = 0.8, eps_hat = 3 (the paper's surface gains)
        # the paper's surface gains leave eps M / Kd = 8 mN.m of switching torque here:
        # scaled up so that the hitting term can hold gravity and friction
        "tuned": {
            **_pair("FSMC_KP", 20.0, 20.0), **_pair("FSMC_KI", 20.0, 20.0), **_pair("FSMC_KD", 1.0, 1.0),
            **_pair("FSMC_EPS_HAT", 20.0, 20.0), **_pair("FSMC_DEPS_MAX", 20.0, 20.0),
            **_pair("FSMC_DELTA", 0.02, 0.02), **_pair("FSMC_S_SCALE", 0.05, 0.05),
            **_pair("FSMC_DS_SCALE", 1.0, 1.0), "SPEED_FILTER_HZ": 10.0,
        },
        "paper": {
            **_pair("FSMC_KP", 4.2, 4.2), **_pair("FSMC_KI", 2.4, 2.4), **_pair("FSMC_KD", 0.8, 0.8),
            **_pair("FSMC_EPS_HAT", 3.0, 3.0),
        },
    },
}


#: the per-joint PARAMs, by the prefix their joint number j = 1..N follows (the rest are global)
JOINT_PARAMS = ("KP", "KI", "KD", "SMC_K", "SMC_H", "ASMC_H", "ASMC_KTR0_", "ASMC_KC0_", "ASMC_ADAPT_M",
                "FSMC_KP", "FSMC_KI", "FSMC_KD", "FSMC_EPS_HAT", "FSMC_DEPS_MAX", "FSMC_DELTA",
                "FSMC_S_SCALE", "FSMC_DS_SCALE")


def joint_param(name: str) -> tuple[str, int] | None:
    """(prefix, j) of a per-joint gain's name (``KP2`` -> ("KP", 2)); None for a global one."""
    for prefix in sorted(JOINT_PARAMS, key=len, reverse=True):
        rest = name[len(prefix):]
        if name.startswith(prefix) and rest.isdigit() and rest[0] != "0":
            return prefix, int(rest)
    return None


def preset_params(controller: str, preset: str, n_joints: int = 2,
                  given: Collection[str] = ()) -> dict[str, float]:
    """The PARAMs of a named preset for a device of ``n_joints`` joints; KeyError names what exists.

    The presets are written per joint for the orthosis's 2 joints. On another device a gain
    the preset gives every joint alike is given to each of its N joints (the preset's default);
    one that differs between the joints has no meaning there: ValueError naming the gain and
    the fix (the scenario's ``controller.params``, one value per joint), unless ``given`` (the
    names the scenario sets) has that gain for every joint."""
    try:
        table = PRESETS[controller]
    except KeyError:
        raise KeyError(f"unknown controller {controller!r}; known: {', '.join(PRESETS)}") from None
    try:
        params = dict(table[preset])
    except KeyError:
        raise KeyError(f"controller {controller} has no preset {preset!r}; "
                       f"known: {', '.join(table)}") from None
    if n_joints == 2:
        return params
    out: dict[str, float] = {}
    for name, v in params.items():
        jp = joint_param(name)
        if jp is None:
            out[name] = v
            continue
        prefix, j = jp
        if j != 1:
            continue
        values = [params[f"{prefix}{k}"] for k in (1, 2)]
        if values[0] != values[1] and not all(f"{prefix}{k}" in given for k in range(1, n_joints + 1)):
            names = ", ".join(f"{prefix}{k}" for k in range(1, n_joints + 1))
            raise ValueError(f"preset {controller}/{preset} gives {prefix}1, {prefix}2 = {values[0]:g}, "
                             f"{values[1]:g} for the orthosis's 2 joints; a {n_joints}-joint device needs "
                             f"its own: set {names} in controller.params, or choose a preset with one "
                             f"value for every joint")
        for k in range(1, n_joints + 1):
            out[f"{prefix}{k}"] = v
    return out

# the 10 ms preset keeps the weighting it was tuned with (R = 0.1, c = 1500): no shipped scenario
# runs it, its fig. 5 tracking is limited by the period, not by w (RMSE 0.48/0.88 deg with the
# 1 ms weighting against 0.50/0.91), and with R = 0.12, c = 3000 the later yield leaves the
# tracking after a release 0.09 deg worse than without the impedance part (0.84 against 0.76 deg
# gradual, 0.89 against 0.81 fast), past rig reproduce's one-count tolerance (0.073 deg)
PRESETS["ASMC"]["tuned_10ms"] = {**PRESETS["ASMC"]["tuned"], **_pair("ASMC_H", 0.03, 0.03),
                                 "ASMC_EPS_S": 0.02, "ASMC_ALPHA": 0.5, "IMP_R": 0.1, "IMP_C": 1500.0}

# f_hat from the firmware's Kalman filter (est_kf.c) instead of the momentum observer: it
# reacts sooner (about 35 ms against 110 ms to a step, docs/estimator.md), so w falls a
# little later for the same R; R = 0.09 N.m keeps the gradual-push peak where it was (with the
# weighting's steepness c = 1500 it was tuned with: the filter takes out the nominal friction,
# so its f_hat needs less room above it than the observer's)
PRESETS["ASMC"]["tuned_kf"] = {**PRESETS["ASMC"]["tuned"], "EST_KIND": 1.0, "IMP_R": 0.09, "IMP_C": 1500.0}

/*
 * A minimal firmware written from docs/ alone: docs/protocol.md (framing,
 * messages, handshake, ticks, safe state, watchdogs, recovery, the trajectory,
 * the firmware's models), docs/controllers.md (PID) and docs/safety.md. It
 * shares no code with firmware/core; its PARAM table (params.h) is generated
 * from docs/protocol.md by tests/test_docsfw.py. PID only (IDENT says so).
 *
 *     docsfw --device /dev/pts/N
 *
 * tests/test_docsfw.py builds it and runs `rig conform` on it: that the docs
 * are enough to write a conforming firmware is the test.
 */
#define _POSIX_C_SOURCE 200809L
#define _DEFAULT_SOURCE

#include <errno.h>
#include <fcntl.h>
#include <math.h>
#include <poll.h>
#include <signal.h>
#include <stdint.h>
#include <stdio.h>
#include <string.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include "params.h" /* N_PARAMS, PARAM_ID[], PARAM_RANGE[], PARAM_DEFAULT[], P_<NAME> */

enum { R_ANY, R_NONZERO, R_POS, R_NONNEG, R_UNIT, R_FLAG, R_CLOSED };
enum { IDLE = 0, RUN = 1, SAFE = 2 };
enum { F_SILENCE = 1, F_BAD = 2, F_POT1 = 4, F_CUR1 = 16, F_DIAG1 = 64, F_GUARD = 256, F_OVER = 512,
       F_LIMIT = 1024, F_INTER = 2048 };
#define SELF_CLEARING (F_SILENCE | F_BAD | F_GUARD)
#define PI 3.14159265358979323846

static int g_fd = -1;
static volatile sig_atomic_t g_stop = 0;

/* ---- framing: COBS(id | payload | crc_lo crc_hi) 0x00 ------------------------------ */

static uint16_t crc16(const uint8_t *d, size_t n)
{
    uint16_t c = 0xFFFF;
    size_t i;
    int b;
    for (i = 0; i < n; ++i) {
        c ^= (uint16_t)(d[i] << 8);
        for (b = 0; b < 8; ++b) {
            c = (uint16_t)((c & 0x8000) ? (c << 1) ^ 0x1021 : c << 1);
        }
    }
    return c;
}

static void send_msg(uint8_t id, const uint8_t *payload, size_t len)
{
    uint8_t raw[32], out[40];
    size_t n = 0, o = 1, code_at = 0, i;
    uint16_t c;
    raw[n++] = id;
    memcpy(&raw[n], payload, len);
    n += len;
    c = crc16(raw, n);
    raw[n++] = (uint8_t)(c & 0xFF);
    raw[n++] = (uint8_t)(c >> 8);
    for (i = 0; i < n; ++i) {
        if (raw[i] == 0) {
            out[code_at] = (uint8_t)(o - code_at);
            code_at = o++;
        } else {
            out[o++] = raw[i];
        }
    }
    out[code_at] = (uint8_t)(o - code_at);
    out[o++] = 0;
    if (write(g_fd, out, o) < 0) {
        g_stop = 1;
    }
}

/* ---- little-endian bit fields --------------------------------------------------------- */

static uint32_t get_bits(const uint8_t *p, int start, int len)
{
    uint64_t v = 0;
    int i;
    for (i = 0; i < 8; ++i) {
        v |= (uint64_t)p[i] << (8 * i);
    }
    return (uint32_t)((v >> start) & ((len == 32) ? 0xFFFFFFFFu : ((1ull << len) - 1)));
}

static void put_bits(uint8_t *p, int start, int len, int64_t value)
{
    uint64_t v = 0, mask = (len == 64) ? ~0ull : ((1ull << len) - 1);
    int i;
    for (i = 0; i < 8; ++i) {
        v |= (uint64_t)p[i] << (8 * i);
    }
    v = (v & ~(mask << start)) | (((uint64_t)value & mask) << start);
    for (i = 0; i < 8; ++i) {
        p[i] = (uint8_t)(v >> (8 * i));
    }
}

static int64_t scaled(double value, double scale, int len, int is_signed)
{
    double r = floor(value / scale + 0.5);
    double hi = is_signed ? (double)((1ll << (len - 1)) - 1) : (double)((1ll << len) - 1);
    double lo = is_signed ? -(double)(1ll << (len - 1)) : 0.0;
    return (int64_t)(r > hi ? hi : (r < lo ? lo : r));
}

static int32_t sign_extend(uint32_t v, int len)
{
    const uint32_t m = 1u << (len - 1);
    return (int32_t)((v ^ m) - m);
}

/* ---- the firmware's state ---------------------------------------------------------- */

static struct {
    double p[N_PARAMS];
    int n_params, invalid, bad_pid, bad_wp;
    double wp_t[64], wp_q[64][2];
    int wp_set[64];
    int n_wp, ctl, period, level, start;
    unsigned timeout_ms, bad_limit, rate, pacing;
    int state;
    unsigned faults;
    int have_tick;
    uint32_t tick, t0, last_sensor;
    double last_rx;
    int have_rx;
    int implausible[4], recover;
    unsigned over[2], inter[2];
    unsigned bad_frames, bad_run;
    /* control */
    int have_prev, have_obs;
    double prev_q[2], omega[2], integral[2], obs_i[2], p0[2], f_hat[2];
    double duty[2], tau[2], s[2], q_d[2];
    int enable;
} fw;

static double now_s(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

static void control_reset(void)
{
    int j;
    fw.have_prev = fw.have_obs = 0;
    for (j = 0; j < 2; ++j) {
        fw.omega[j] = fw.integral[j] = fw.f_hat[j] = fw.duty[j] = fw.tau[j] = fw.s[j] = 0.0;
    }
    fw.enable = 0;
}

static void reset_all(void)
{
    int i;
    for (i = 0; i < N_PARAMS; ++i) {
        fw.p[i] = PARAM_DEFAULT[i];
    }
    memset(fw.wp_set, 0, sizeof(fw.wp_set));
    fw.n_params = fw.invalid = 0;
    fw.bad_pid = 0xFFFF;
    fw.bad_wp = 0xFF;
    fw.state = IDLE;
    fw.faults = 0;
    fw.have_tick = fw.have_rx = 0;
    fw.n_wp = 0;
    fw.period = 1;
    control_reset();
}

static void enter_safe(unsigned bit)
{
    fw.faults |= bit;
    fw.recover = 0;
    if (fw.state == IDLE) {
        return;
    }
    fw.state = SAFE;
    fw.duty[0] = fw.duty[1] = 0.0;
    fw.enable = 0;
}

/* The table's one closed range is CONTROLLER_JOINTS' (docs/protocol.md "Joints under test"), a
 * whole number. This firmware runs only the PID, and a held joint's hold is the PID with its own
 * gains, so any mask it accepts runs as every joint does */
static int accepts(int i, double v)
{
    const int rng = PARAM_RANGE[i];
    if (!isfinite(v)) {
        return 0;
    }
    switch (rng) {
    case R_CLOSED: return v >= PARAM_LO[i] && v <= PARAM_HI[i] && floor(v) == v;
    case R_NONZERO: return v != 0.0;
    case R_POS: return v > 0.0;
    case R_NONNEG: return v >= 0.0;
    case R_UNIT: return v > 0.0 && v <= 1.0;
    default: return 1;
    }
}

/* ---- answers ------------------------------------------------------------------------ */

static void answer(void)
{
    uint8_t b[8];
    const uint32_t k = fw.tick & 0xFFF;
    memset(b, 0, 8);
    put_bits(b, 0, 12, k);
    put_bits(b, 12, 4, fw.ctl);
    put_bits(b, 16, 16, scaled(fw.q_d[0] * 180.0 / PI, 0.01, 16, 1));
    put_bits(b, 32, 16, scaled(fw.q_d[1] * 180.0 / PI, 0.01, 16, 1));
    put_bits(b, 48, 16, fw.bad_frames & 0xFFFF);
    send_msg(0x50, b, 8);
    memset(b, 0, 8);
    put_bits(b, 0, 16, scaled(fw.tau[0], 1e-5, 16, 1));
    put_bits(b, 16, 16, scaled(fw.tau[1], 1e-5, 16, 1));
    put_bits(b, 32, 16, scaled(fw.s[0], 1e-4, 16, 1));
    put_bits(b, 48, 16, scaled(fw.s[1], 1e-4, 16, 1));
    send_msg(0x51, b, 8);
    if (fw.level >= 1) {
        memset(b, 0, 8);
        send_msg(0x52, b, 8);
        put_bits(b, 0, 16, scaled(1.0, 2e-5, 16, 0));
        put_bits(b, 16, 16, scaled(fw.f_hat[0], 1e-5, 16, 1));
        put_bits(b, 32, 16, scaled(fw.f_hat[1], 1e-5, 16, 1));
        send_msg(0x53, b, 8);
    }
    memset(b, 0, 8);
    put_bits(b, 0, 12, k);
    put_bits(b, 12, 4, fw.state);
    put_bits(b, 16, 16, scaled(fw.duty[0], 1e-4, 16, 1));
    put_bits(b, 32, 16, scaled(fw.duty[1], 1e-4, 16, 1));
    put_bits(b, 48, 1, fw.enable && fw.state == RUN);
    put_bits(b, 49, 1, fw.enable && fw.state == RUN);
    put_bits(b, 50, 14, fw.faults & 0x3FFF);
    send_msg(0x41, b, 8);
}

/* ---- the trajectory and the PID (docs/protocol.md "The trajectory") --------------- */

static double sig(double x) { return 1.0 / (1.0 + exp(-x)); }

static void reference(double t, double q[2], double dq[2])
{
    int k = 0, j;
    dq[0] = dq[1] = 0.0;
    if (fw.n_wp == 0) {
        q[0] = q[1] = 0.0;
        return;
    }
    if (t <= fw.wp_t[0]) {
        q[0] = fw.wp_q[0][0];
        q[1] = fw.wp_q[0][1];
        return;
    }
    while (k + 1 < fw.n_wp && t >= fw.wp_t[k + 1]) {
        ++k;
    }
    if (k + 1 >= fw.n_wp) {
        q[0] = fw.wp_q[fw.n_wp - 1][0];
        q[1] = fw.wp_q[fw.n_wp - 1][1];
        return;
    }
    {
        const double T = fw.wp_t[k + 1] - fw.wp_t[k], u = (t - fw.wp_t[k]) / T;
        double frac, rate;
        if (fw.p[P_TRAJ_SHAPE] != 0.0) {
            frac = 0.5 * (1.0 - cos(PI * u));
            rate = 0.5 * PI * sin(PI * u) / T;
        } else {
            const double a = fw.p[P_TRAJ_STEEPNESS], span = sig(a / 2) - sig(-a / 2), s = sig(a * (u - 0.5));
            frac = (s - sig(-a / 2)) / span;
            rate = s * (1.0 - s) * a / (span * T);
        }
        for (j = 0; j < 2; ++j) {
            const double d = fw.wp_q[k + 1][j] - fw.wp_q[k][j];
            q[j] = fw.wp_q[k][j] + d * frac;
            dq[j] = d * rate;
        }
    }
}

static void control_step(const unsigned pot[2], const unsigned cur[2])
{
    const double *p = fw.p;
    const double dt = (double)fw.period / (double)fw.rate;
    const double alpha = 1.0 - exp(-2.0 * PI * p[P_SPEED_FILTER_HZ] * dt);
    const int zero_pot[2] = {P_POT1_ZERO_COUNTS, P_POT2_ZERO_COUNTS};
    const int per_pot[2] = {P_POT1_DEG_PER_COUNT, P_POT2_DEG_PER_COUNT};
    const int zero_cur[2] = {P_CUR1_ZERO_COUNTS, P_CUR2_ZERO_COUNTS};
    const int per_cur[2] = {P_CUR1_AMPS_PER_COUNT, P_CUR2_AMPS_PER_COUNT};
    const int kp[2] = {P_KP1, P_KP2}, ki[2] = {P_KI1, P_KI2}, kd[2] = {P_KD1, P_KD2};
    const double m[2] = {p[P_MODEL_M1], p[P_MODEL_M2]};
    double q[2], amps[2], tau_m[2], g[2], dq_d[2];
    int j;
    for (j = 0; j < 2; ++j) {
        q[j] = ((double)pot[j] - p[zero_pot[j]]) * p[per_pot[j]] * PI / 180.0;
        amps[j] = ((double)cur[j] - p[zero_cur[j]]) * p[per_cur[j]];
        if (fw.have_prev) {
            fw.omega[j] += alpha * ((q[j] - fw.prev_q[j]) / dt - fw.omega[j]);
        }
        fw.prev_q[j] = q[j];
        tau_m[j] = p[P_EST_SOURCE] != 0.0 ? fw.tau[j] : p[P_MOTOR_KT_OUT] * amps[j];
    }
    fw.have_prev = 1;
    /* the momentum observer: r = K_O (M w - p0 - int(tau_m + g + r) dt) */
    g[0] = sin(q[0]) * (p[P_MODEL_G1_A] + p[P_MODEL_G1_B] * cos(q[1]));
    g[1] = p[P_MODEL_G1_B] * cos(q[0]) * sin(q[1]);
    for (j = 0; j < 2; ++j) {
        if (!fw.have_obs) {
            fw.obs_i[j] = 0.0;
            fw.p0[j] = m[j] * fw.omega[j];
            fw.f_hat[j] = 0.0;
        } else {
            fw.obs_i[j] += (tau_m[j] + g[j] + fw.f_hat[j]) * dt;
            fw.f_hat[j] = p[P_EST_KO] * (m[j] * fw.omega[j] - fw.p0[j] - fw.obs_i[j]);
        }
        if (fabs(fw.f_hat[j]) > p[P_INTERACTION_LIMIT_NM]) {
            fw.inter[j] += (unsigned)fw.period;
            if ((double)fw.inter[j] * 1000.0 / (double)fw.rate >= p[P_INTERACTION_MS]) {
                enter_safe(F_INTER);
            }
        } else {
            fw.inter[j] = 0;
        }
    }
    fw.have_obs = 1;
    reference((double)(fw.tick - fw.t0) / (double)fw.rate, fw.q_d, dq_d);
    for (j = 0; j < 2; ++j) {
        fw.s[j] = q[j] - fw.q_d[j];
    }
    if (fw.state != RUN) {
        return;
    }
    for (j = 0; j < 2; ++j) {
        const double tmax = p[P_TAU_MAX], delta = fw.s[j], ddelta = fw.omega[j] - dq_d[j];
        double u = 0.0, v, d;
        if (fw.ctl == 0) {
            const double integral = fw.integral[j] + delta * dt;
            u = -(p[kp[j]] * delta + p[kd[j]] * ddelta + p[ki[j]] * integral);
            if (!((u > tmax && delta <= 0.0) || (u < -tmax && delta >= 0.0))) {
                fw.integral[j] = integral;
            }
        }
        fw.tau[j] = u > tmax ? tmax : (u < -tmax ? -tmax : u);
        v = p[P_MOTOR_R_OHM] * fw.tau[j] / p[P_MOTOR_KT_OUT];
        if (p[P_BACKEMF_COMP] != 0.0) {
            v += p[P_MOTOR_KE_OUT] * fw.omega[j];
        }
        d = v / p[P_SUPPLY_V];
        fw.duty[j] = d > p[P_DUTY_MAX] ? p[P_DUTY_MAX] : (d < -p[P_DUTY_MAX] ? -p[P_DUTY_MAX] : d);
    }
    fw.enable = 1;
}

/* ---- messages ------------------------------------------------------------------------ */

static uint32_t timeout_ticks(void)
{
    const uint32_t t = fw.timeout_ms * fw.rate / 1000u;
    return t ? t : 1u;
}

static int control_tick(void) { return ((fw.tick - fw.t0) % (uint32_t)fw.period) == 0; }

static void set_tick(uint32_t t)
{
    if (!fw.have_tick) {
        fw.have_tick = 1;
        fw.t0 = fw.last_sensor = t;
    }
    fw.tick = t;
}

static void try_recover(void)
{
    if (fw.state != SAFE || (fw.faults & ~(unsigned)SELF_CLEARING)) {
        return;
    }
    if (++fw.recover >= 20) {
        fw.faults &= ~(unsigned)SELF_CLEARING;
        control_reset();
        fw.state = RUN;
    }
}

static void on_hello(const uint8_t *m)
{
    uint8_t b[8];
    reset_all();
    fw.rate = get_bits(m, 8, 16);
    if (fw.rate == 0) {
        fw.rate = 1000;
    }
    fw.pacing = get_bits(m, 24, 8);
    memset(b, 0, 8);
    put_bits(b, 0, 8, 2);   /* protocol version */
    put_bits(b, 16, 8, 1);  /* 0.1.0 */
    put_bits(b, 32, 8, 64); /* max waypoints */
    put_bits(b, 40, 8, 1);  /* PID only */
    send_msg(0x11, b, 8);
}

static void on_param(const uint8_t *m)
{
    const unsigned id = get_bits(m, 0, 16);
    uint32_t bits = get_bits(m, 16, 32);
    float v;
    int i, ok = 0;
    memcpy(&v, &bits, 4);
    for (i = 0; i < N_PARAMS; ++i) {
        if (PARAM_ID[i] == id) {
            ok = accepts(i, (double)v);
            if (ok) {
                fw.p[i] = (double)v;
            }
            break;
        }
    }
    if (!ok && !fw.invalid) {
        fw.invalid = 1;
        fw.bad_pid = (int)id;
    }
    if (fw.n_params < 255) {
        fw.n_params++;
    }
}

static void on_waypoint(const uint8_t *m)
{
    const unsigned i = get_bits(m, 0, 8);
    if (i >= 64) {
        if (fw.bad_wp == 0xFF) {
            fw.bad_wp = (int)i;
        }
        fw.invalid = 1;
        return;
    }
    fw.wp_t[i] = 0.001 * get_bits(m, 8, 24);
    fw.wp_q[i][0] = 0.01 * sign_extend(get_bits(m, 32, 16), 16) * PI / 180.0;
    fw.wp_q[i][1] = 0.01 * sign_extend(get_bits(m, 48, 16), 16) * PI / 180.0;
    fw.wp_set[i] = 1;
}

static void on_config(const uint8_t *m)
{
    const int ctl = (int)get_bits(m, 0, 8), period = (int)get_bits(m, 8, 8);
    const int n_wp = (int)get_bits(m, 40, 8), n_params = (int)get_bits(m, 48, 8);
    uint8_t b[8];
    int result = 0, k;
    if (ctl > 3) {
        result = 1;
    } else if (period == 0) {
        result = 2;
    } else if (n_params != fw.n_params) {
        result = 3;
    } else if (n_wp > 64) {
        result = 4;
    } else if (fw.invalid) {
        result = 5;
    }
    for (k = 0; result == 0 && k < n_wp; ++k) {
        if (!fw.wp_set[k] || (k > 0 && !(fw.wp_t[k] > fw.wp_t[k - 1]))) {
            result = 4;
        }
    }
    memset(b, 0, 8);
    put_bits(b, 0, 8, result);
    put_bits(b, 8, 8, ctl);
    put_bits(b, 16, 8, period);
    put_bits(b, 24, 8, fw.n_params);
    put_bits(b, 32, 16, fw.bad_pid);
    put_bits(b, 48, 8, fw.bad_wp);
    send_msg(0x21, b, 8);
    if (result != 0) {
        fw.state = IDLE;
        return;
    }
    fw.ctl = ctl;
    fw.period = period;
    fw.timeout_ms = get_bits(m, 16, 16);
    fw.timeout_ms = fw.timeout_ms ? fw.timeout_ms : 1;
    fw.bad_limit = get_bits(m, 32, 8);
    fw.bad_limit = fw.bad_limit ? fw.bad_limit : 1;
    fw.n_wp = n_wp;
    fw.level = (int)get_bits(m, 57, 2);
    control_reset();
    fw.faults = 0;
    memset(fw.implausible, 0, sizeof(fw.implausible));
    fw.over[0] = fw.over[1] = fw.inter[0] = fw.inter[1] = 0;
    fw.recover = 0;
    fw.have_tick = fw.have_rx = 0;
    fw.state = get_bits(m, 56, 1) ? RUN : IDLE;
}

static void on_sensor(const uint8_t *m)
{
    const uint32_t raw = get_bits(m, 0, 12), status = get_bits(m, 12, 4);
    const unsigned pot[2] = {get_bits(m, 16, 12), get_bits(m, 28, 12)};
    const unsigned cur[2] = {get_bits(m, 40, 12), get_bits(m, 52, 12)};
    const int zero_pot[2] = {P_POT1_ZERO_COUNTS, P_POT2_ZERO_COUNTS};
    const int per_pot[2] = {P_POT1_DEG_PER_COUNT, P_POT2_DEG_PER_COUNT};
    const int zero_cur[2] = {P_CUR1_ZERO_COUNTS, P_CUR2_ZERO_COUNTS};
    const int per_cur[2] = {P_CUR1_AMPS_PER_COUNT, P_CUR2_AMPS_PER_COUNT};
    const int qmin[2] = {P_Q1_MIN_DEG, P_Q2_MIN_DEG}, qmax[2] = {P_Q1_MAX_DEG, P_Q2_MAX_DEG};
    const double *p = fw.p;
    const double margin = p[P_POT_RAIL_MARGIN];
    uint32_t gap;
    int j;
    if (fw.state == IDLE) {
        return;
    }
    if (!fw.have_tick) {
        set_tick(raw);
    } else {
        const uint32_t d = (raw - fw.tick) & 0xFFFu;
        if (d == 0 || d >= 2048) {
            return;
        }
        set_tick(fw.tick + d);
    }
    fw.have_rx = 1;
    fw.last_rx = now_s();
    gap = fw.tick - fw.last_sensor;
    fw.last_sensor = fw.tick;
    if (gap > timeout_ticks()) {
        enter_safe(F_SILENCE);
    } else {
        try_recover();
    }
    for (j = 0; j < 2; ++j) {
        const double c = (double)pot[j];
        const double amps = ((double)cur[j] - p[zero_cur[j]]) * p[per_cur[j]];
        const int rail = c <= margin || c >= 4095.0 - margin;
        fw.implausible[j] = rail ? fw.implausible[j] + 1 : 0;
        if (fw.implausible[j] >= 3) {
            enter_safe((unsigned)F_POT1 << j);
        }
        fw.implausible[2 + j] = fabs(amps) > p[P_CURRENT_MAX_A] ? fw.implausible[2 + j] + 1 : 0;
        if (fw.implausible[2 + j] >= 3) {
            enter_safe((unsigned)F_CUR1 << j);
        }
        if (fabs(amps) > p[P_OVERCURRENT_A]) {
            if ((double)++fw.over[j] * 1000.0 / (double)fw.rate >= p[P_OVERCURRENT_MS]) {
                enter_safe(F_OVER);
            }
        } else if (fw.over[j] > 0) {
            fw.over[j]--;
        }
        if (!rail) {
            const double deg = (c - p[zero_pot[j]]) * p[per_pot[j]];
            if (deg < p[qmin[j]] || deg > p[qmax[j]]) {
                enter_safe(F_LIMIT);
            }
        }
        if (status & (1u << j)) {
            enter_safe((unsigned)F_DIAG1 << j);
        }
    }
    if (control_tick()) {
        control_step(pot, cur);
        answer();
    }
}

static void on_clock(const uint8_t *m)
{
    const uint32_t reason = get_bits(m, 12, 4), full = get_bits(m, 16, 32);
    if (fw.state == IDLE) {
        return;
    }
    fw.have_rx = 1;
    fw.last_rx = now_s();
    if (reason == 3) { /* RESYNC: not answered */
        if (full != 0 && (!fw.have_tick || (int32_t)(full - 1u - fw.tick) > 0)) {
            if (!fw.have_tick) {
                set_tick(full - 1u);
                fw.t0 = full;
            }
            fw.tick = full - 1u;
        }
        return;
    }
    if (fw.have_tick && (int32_t)(full - fw.tick) <= 0) {
        return;
    }
    set_tick(full);
    if (fw.tick - fw.last_sensor >= timeout_ticks()) {
        enter_safe(F_SILENCE);
    }
    if (control_tick()) {
        answer();
    }
}

static void on_bad_frame(void)
{
    fw.bad_frames = (fw.bad_frames + 1) & 0xFFFF;
    if (++fw.bad_run >= fw.bad_limit) {
        enter_safe(F_BAD);
    }
}

/* ---- the byte stream ------------------------------------------------------------------ */

static void on_block(const uint8_t *block, size_t n)
{
    uint8_t raw[32];
    size_t i = 0, o = 0;
    static const int lengths[256] = {[0x10] = 4, [0x22] = 6, [0x23] = 8, [0x20] = 8, [0x40] = 8, [0x42] = 6};
    while (i < n) {
        const uint8_t code = block[i++];
        uint8_t k;
        if (code == 0 || i + code - 1u > n) {
            on_bad_frame();
            return;
        }
        for (k = 1; k < code; ++k) {
            raw[o++] = block[i++];
        }
        if (code < 0xFF && i < n) {
            raw[o++] = 0;
        }
    }
    if (o < 3 || crc16(raw, o - 2) != (uint16_t)(raw[o - 2] | (raw[o - 1] << 8)) ||
        lengths[raw[0]] == 0 || (size_t)lengths[raw[0]] != o - 3) {
        on_bad_frame();
        return;
    }
    fw.bad_run = 0;
    {
        uint8_t msg[8];
        memset(msg, 0, 8);
        memcpy(msg, &raw[1], o - 3);
        switch (raw[0]) {
        case 0x10: on_hello(msg); break;
        case 0x22: on_param(msg); break;
        case 0x23: on_waypoint(msg); break;
        case 0x20: on_config(msg); break;
        case 0x40: on_sensor(msg); break;
        default: on_clock(msg); break;
        }
    }
}

static void on_signal(int sig)
{
    (void)sig;
    g_stop = 1;
}

int main(int argc, char **argv)
{
    static uint8_t buf[64];
    size_t n = 0;
    int overflow = 0;
    struct termios tio;
    struct sigaction sa;
    if (argc != 3 || strcmp(argv[1], "--device") != 0) {
        fprintf(stderr, "usage: %s --device PATH\n", argv[0]);
        return 2;
    }
    g_fd = open(argv[2], O_RDWR | O_NOCTTY);
    if (g_fd < 0) {
        fprintf(stderr, "docsfw: %s: %s\n", argv[2], strerror(errno));
        return 3;
    }
    if (tcgetattr(g_fd, &tio) == 0) {
        cfmakeraw(&tio);
        (void)tcsetattr(g_fd, TCSANOW, &tio);
    }
    memset(&sa, 0, sizeof(sa));
    sa.sa_handler = on_signal;
    sigaction(SIGTERM, &sa, NULL);
    reset_all();
    fw.rate = 1000;
    while (!g_stop) {
        struct pollfd pfd = {g_fd, POLLIN, 0};
        const int r = poll(&pfd, 1, 1);
        if (r > 0 && (pfd.revents & POLLIN)) {
            uint8_t in[512];
            const ssize_t got = read(g_fd, in, sizeof(in));
            ssize_t i;
            if (got <= 0) {
                break; /* the rig closed its end */
            }
            for (i = 0; i < got; ++i) {
                if (in[i] != 0) {
                    if (n >= 22) {
                        overflow = 1;
                        n = 0;
                    } else if (!overflow) {
                        buf[n++] = in[i];
                    }
                    continue;
                }
                if (overflow) {
                    on_bad_frame();
                } else if (n > 0) {
                    on_block(buf, n);
                }
                n = 0;
                overflow = 0;
            }
        } else if (r > 0) {
            break;
        }
        if (fw.have_rx && fw.state == RUN) {
            const double limit = fw.pacing == 1 ? fw.timeout_ms : (fw.timeout_ms > 3000 ? fw.timeout_ms : 3000);
            if ((now_s() - fw.last_rx) * 1000.0 > limit) {
                enter_safe(fw.pacing == 1 ? F_SILENCE : F_GUARD);
                answer();
            }
        }
    }
    close(g_fd);
    return 0;
}

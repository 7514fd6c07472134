#include "fw.h"

#include <math.h>
#include <string.h>

#include "gen/proto_msgs.h"

#define DEG2RAD 0.017453292519943295f

static void emit(fw_t *fw, fw_event_t ev)
{
    if (fw->on_event != NULL) {
        fw->on_event(fw->event_ctx, ev, fw->tick, fw->faults);
    }
}

static void set_defaults(fw_params_t *p)
{
    int j;
    for (j = 0; j < 2; ++j) {
        p->pid.kp[j] = 4.0f;
        p->pid.ki[j] = 20.0f;
        p->pid.kd[j] = 0.08f;
        p->pot[j].zero_counts = 2048.0f;
        p->pot[j].per_count = 300.0f / 4096.0f;
        p->cur[j].zero_counts = 2048.0f;
        p->cur[j].per_count = (3.3f / 4096.0f) / 0.066f;
        p->q_min_deg[j] = -45.0f;
        p->q_max_deg[j] = 45.0f;
    }
    p->motor.r_ohm = 16.0f;
    p->motor.kt_out = 0.435f;
    p->motor.ke_out = 0.787f;
    p->motor.supply_v = 12.0f;
    p->motor.duty_max = 1.0f;
    p->motor.backemf_comp = 1;
    p->tau_max = 0.29f;
    p->speed_filter_hz = 25.0f;
    p->pot_rail_margin = 8.0f;
    p->current_max_a = 2.0f;
}

void fw_init(fw_t *fw, const fw_io_t *io)
{
    memset(fw, 0, sizeof(*fw));
    fw->io = io;
    fw->tick_rate_hz = 1000u;
    fw->period_ticks = 1u;
    fw->link_timeout_ms = 50u;
    fw->bad_frame_limit = 10u;
    fw->state = FW_STATE_IDLE;
    set_defaults(&fw->p);
    traj_init(&fw->traj);
}

static fw_status_t send(fw_t *fw, uint16_t id, const uint8_t *buf, size_t len)
{
    if (fw->io == NULL || fw->io->send == NULL) {
        return FW_ERR_SEND;
    }
    return fw->io->send(fw->io->ctx, id, buf, len) == HAL_OK ? FW_OK : FW_ERR_SEND;
}

static void control_reset(fw_t *fw)
{
    ctl_pid_reset(&fw->pid);
    fw->have_prev = 0;
    fw->omega_f[0] = fw->omega_f[1] = 0.0f;
    fw->duty[0] = fw->duty[1] = 0.0f;
    fw->tau[0] = fw->tau[1] = 0.0f;
    fw->s[0] = fw->s[1] = 0.0f;
    fw->enable = 0u;
}

static void enter_safe(fw_t *fw, uint16_t fault)
{
    const int was_safe = (fw->state == FW_STATE_SAFE);
    fw->faults = (uint16_t)(fw->faults | fault);
    fw->recover_count = 0u;
    if (fw->state == FW_STATE_IDLE) {
        return; /* not armed: nothing to make safe, but the fault is reported */
    }
    fw->state = FW_STATE_SAFE;
    fw->duty[0] = fw->duty[1] = 0.0f;
    fw->enable = 0u;
    if (!was_safe) {
        emit(fw, FW_EV_SAFE_ENTER);
    }
}

/* ---- handshake ------------------------------------------------------------ */

static fw_status_t on_hello(fw_t *fw, const uint8_t *payload, size_t len)
{
    struct proto_msgs_hello_t h;
    struct proto_msgs_ident_t id;
    uint8_t buf[PROTO_MSGS_IDENT_LENGTH];
    if (proto_msgs_hello_unpack(&h, payload, len) != 0) {
        return FW_ERR_LENGTH;
    }
    fw->pacing = h.pacing;
    fw->tick_rate_hz = h.tick_rate_hz ? h.tick_rate_hz : 1000u;
    fw->params_received = 0u;
    fw->params_invalid = 0u;
    fw->state = FW_STATE_IDLE;
    fw->faults = 0u;
    fw->have_tick = 0;
    fw->have_rx_us = 0;
    control_reset(fw);
    emit(fw, FW_EV_HELLO);
    memset(&id, 0, sizeof(id));
    id.protocol_version = FW_PROTOCOL_VERSION;
    id.fw_major = FW_VERSION_MAJOR;
    id.fw_minor = FW_VERSION_MINOR;
    id.fw_patch = FW_VERSION_PATCH;
    id.max_waypoints = FW_MAX_WAYPOINTS;
    id.controllers = 1u; /* bit per controller id supported */
    id.capabilities = 0u;
    if (proto_msgs_ident_pack(buf, &id, sizeof(buf)) < 0) {
        return FW_ERR_LENGTH;
    }
    return send(fw, PROTO_MSGS_IDENT_FRAME_ID, buf, sizeof(buf));
}

static int finite_pos(float v) { return isfinite(v) && v > 0.0f; }

static void set_param(fw_t *fw, uint16_t pid, float v)
{
    fw_params_t *p = &fw->p;
    int ok = isfinite(v);
    switch (pid) {
    case PROTO_MSGS_PARAM_PARAM_ID_KP1_CHOICE: p->pid.kp[0] = v; break;
    case PROTO_MSGS_PARAM_PARAM_ID_KP2_CHOICE: p->pid.kp[1] = v; break;
    case PROTO_MSGS_PARAM_PARAM_ID_KI1_CHOICE: p->pid.ki[0] = v; break;
    case PROTO_MSGS_PARAM_PARAM_ID_KI2_CHOICE: p->pid.ki[1] = v; break;
    case PROTO_MSGS_PARAM_PARAM_ID_KD1_CHOICE: p->pid.kd[0] = v; break;
    case PROTO_MSGS_PARAM_PARAM_ID_KD2_CHOICE: p->pid.kd[1] = v; break;
    case PROTO_MSGS_PARAM_PARAM_ID_POT1_ZERO_COUNTS_CHOICE: p->pot[0].zero_counts = v; break;
    case PROTO_MSGS_PARAM_PARAM_ID_POT1_DEG_PER_COUNT_CHOICE: p->pot[0].per_count = v; ok = ok && v != 0.0f; break;
    case PROTO_MSGS_PARAM_PARAM_ID_POT2_ZERO_COUNTS_CHOICE: p->pot[1].zero_counts = v; break;
    case PROTO_MSGS_PARAM_PARAM_ID_POT2_DEG_PER_COUNT_CHOICE: p->pot[1].per_count = v; ok = ok && v != 0.0f; break;
    case PROTO_MSGS_PARAM_PARAM_ID_CUR1_ZERO_COUNTS_CHOICE: p->cur[0].zero_counts = v; break;
    case PROTO_MSGS_PARAM_PARAM_ID_CUR1_AMPS_PER_COUNT_CHOICE: p->cur[0].per_count = v; ok = ok && v != 0.0f; break;
    case PROTO_MSGS_PARAM_PARAM_ID_CUR2_ZERO_COUNTS_CHOICE: p->cur[1].zero_counts = v; break;
    case PROTO_MSGS_PARAM_PARAM_ID_CUR2_AMPS_PER_COUNT_CHOICE: p->cur[1].per_count = v; ok = ok && v != 0.0f; break;
    case PROTO_MSGS_PARAM_PARAM_ID_MOTOR_R_OHM_CHOICE: p->motor.r_ohm = v; ok = finite_pos(v); break;
    case PROTO_MSGS_PARAM_PARAM_ID_MOTOR_KT_OUT_CHOICE: p->motor.kt_out = v; ok = finite_pos(v); break;
    case PROTO_MSGS_PARAM_PARAM_ID_MOTOR_KE_OUT_CHOICE: p->motor.ke_out = v; break;
    case PROTO_MSGS_PARAM_PARAM_ID_SUPPLY_V_CHOICE: p->motor.supply_v = v; ok = finite_pos(v); break;
    case PROTO_MSGS_PARAM_PARAM_ID_TAU_MAX_CHOICE: p->tau_max = v; ok = finite_pos(v); break;
    case PROTO_MSGS_PARAM_PARAM_ID_DUTY_MAX_CHOICE: p->motor.duty_max = v; ok = finite_pos(v) && v <= 1.0f; break;
    case PROTO_MSGS_PARAM_PARAM_ID_BACKEMF_COMP_CHOICE: p->motor.backemf_comp = v != 0.0f; break;
    case PROTO_MSGS_PARAM_PARAM_ID_SPEED_FILTER_HZ_CHOICE: p->speed_filter_hz = v; ok = finite_pos(v); break;
    case PROTO_MSGS_PARAM_PARAM_ID_TRAJ_STEEPNESS_CHOICE: fw->traj.steepness = v; ok = finite_pos(v); break;
    case PROTO_MSGS_PARAM_PARAM_ID_Q1_MIN_DEG_CHOICE: p->q_min_deg[0] = v; break;
    case PROTO_MSGS_PARAM_PARAM_ID_Q1_MAX_DEG_CHOICE: p->q_max_deg[0] = v; break;
    case PROTO_MSGS_PARAM_PARAM_ID_Q2_MIN_DEG_CHOICE: p->q_min_deg[1] = v; break;
    case PROTO_MSGS_PARAM_PARAM_ID_Q2_MAX_DEG_CHOICE: p->q_max_deg[1] = v; break;
    case PROTO_MSGS_PARAM_PARAM_ID_POT_RAIL_MARGIN_CHOICE: p->pot_rail_margin = v; break;
    case PROTO_MSGS_PARAM_PARAM_ID_CURRENT_MAX_A_CHOICE: p->current_max_a = v; ok = finite_pos(v); break;
    default: ok = 0; break;
    }
    if (!ok) {
        fw->params_invalid = 1u;
    }
}

static fw_status_t on_param(fw_t *fw, const uint8_t *payload, size_t len)
{
    struct proto_msgs_param_t m;
    if (proto_msgs_param_unpack(&m, payload, len) != 0) {
        return FW_ERR_LENGTH;
    }
    set_param(fw, m.param_id, m.value);
    if (fw->params_received < 255u) {
        fw->params_received++;
    }
    return FW_OK;
}

static fw_status_t on_waypoint(fw_t *fw, const uint8_t *payload, size_t len)
{
    struct proto_msgs_waypoint_t m;
    if (proto_msgs_waypoint_unpack(&m, payload, len) != 0) {
        return FW_ERR_LENGTH;
    }
    if (traj_set_waypoint(&fw->traj, m.index, proto_msgs_waypoint_t_decode(m.t),
                          proto_msgs_waypoint_q1_decode(m.q1) * DEG2RAD,
                          proto_msgs_waypoint_q2_decode(m.q2) * DEG2RAD) != 0) {
        fw->params_invalid = 1u;
    }
    return FW_OK;
}

static fw_status_t on_config(fw_t *fw, const uint8_t *payload, size_t len)
{
    struct proto_msgs_config_t c;
    struct proto_msgs_config_ack_t a;
    uint8_t buf[PROTO_MSGS_CONFIG_ACK_LENGTH];
    if (proto_msgs_config_unpack(&c, payload, len) != 0) {
        return FW_ERR_LENGTH;
    }
    memset(&a, 0, sizeof(a));
    a.result = PROTO_MSGS_CONFIG_ACK_RESULT_OK_CHOICE;
    if (c.controller != PROTO_MSGS_CONFIG_CONTROLLER_PID_CHOICE) {
        a.result = PROTO_MSGS_CONFIG_ACK_RESULT_BAD_CONTROLLER_CHOICE;
    } else if (c.control_period_ticks == 0u) {
        a.result = PROTO_MSGS_CONFIG_ACK_RESULT_BAD_PERIOD_CHOICE;
    } else if (c.n_params != fw->params_received) {
        a.result = PROTO_MSGS_CONFIG_ACK_RESULT_PARAM_COUNT_CHOICE;
    } else if (c.n_waypoints > FW_MAX_WAYPOINTS || traj_validate(&fw->traj, c.n_waypoints) != 0) {
        a.result = PROTO_MSGS_CONFIG_ACK_RESULT_WAYPOINT_COUNT_CHOICE;
    } else if (fw->params_invalid) {
        a.result = PROTO_MSGS_CONFIG_ACK_RESULT_BAD_PARAM_VALUE_CHOICE;
    }
    a.controller = c.controller;
    a.control_period_ticks = c.control_period_ticks;
    a.params_received = fw->params_received;
    if (a.result == PROTO_MSGS_CONFIG_ACK_RESULT_OK_CHOICE) {
        const float dt = (float)c.control_period_ticks / (float)fw->tick_rate_hz;
        fw->controller = c.controller;
        fw->period_ticks = c.control_period_ticks;
        fw->link_timeout_ms = c.link_timeout_ms ? c.link_timeout_ms : 1u;
        fw->bad_frame_limit = c.bad_frame_limit ? c.bad_frame_limit : 1u;
        fw->traj.n = c.n_waypoints;
        /* first-order low-pass, exact discretisation: a = 1 - exp(-2 pi fc dt) */
        fw->alpha = 1.0f - expf(-6.2831853f * fw->p.speed_filter_hz * dt);
        control_reset(fw);
        fw->faults = 0u;
        memset(fw->implausible, 0, sizeof(fw->implausible));
        fw->have_tick = 0;
        fw->state = c.start ? FW_STATE_RUN : FW_STATE_IDLE;
        emit(fw, FW_EV_CONFIG_OK);
    } else {
        fw->state = FW_STATE_IDLE;
        emit(fw, FW_EV_CONFIG_REJECTED);
    }
    if (proto_msgs_config_ack_pack(buf, &a, sizeof(buf)) < 0) {
        return FW_ERR_LENGTH;
    }
    return send(fw, PROTO_MSGS_CONFIG_ACK_FRAME_ID, buf, sizeof(buf));
}

/* ---- the tick ------------------------------------------------------------- */

/* Unwraps the 12-bit tick. Returns 1 for a new tick, 0 for a duplicate or
 * an older (reordered) one, which are counted and otherwise ignored. */
static int advance_tick(fw_t *fw, uint16_t raw)
{
    uint16_t delta;
    if (!fw->have_tick) {
        fw->have_tick = 1;
        fw->tick = 0u;
        fw->tick_raw = raw;
        fw->last_sensor_tick = 0u;
        return 1;
    }
    delta = (uint16_t)((raw - fw->tick_raw) & 0x0FFFu);
    if (delta == 0u) {
        fw->duplicates++;
        return 0;
    }
    if (delta >= 0x0800u) {
        fw->stale++;
        return 0;
    }
    fw->tick += delta;
    fw->tick_raw = raw;
    return 1;
}

/* A SENSOR or CLOCK frame: advance the clock; 0 for a duplicate or stale tick. */
static int accept_tick(fw_t *fw, uint16_t raw, uint32_t now_us)
{
    if (!advance_tick(fw, raw)) {
        return 0;
    }
    fw->have_rx_us = 1;
    fw->last_rx_us = now_us;
    return 1;
}

static uint32_t timeout_ticks(const fw_t *fw)
{
    uint32_t t = (uint32_t)fw->link_timeout_ms * fw->tick_rate_hz / 1000u;
    return t ? t : 1u;
}

static void check_plausible(fw_t *fw, int idx, int bad, uint16_t fault)
{
    if (bad) {
        if (fw->implausible[idx] < 255u) {
            fw->implausible[idx]++;
        }
        if (fw->implausible[idx] >= FW_IMPLAUSIBLE_DEBOUNCE) {
            enter_safe(fw, fault);
        }
    } else {
        fw->implausible[idx] = 0u;
    }
}

static void control_step(fw_t *fw, const struct proto_msgs_sensor_t *s)
{
    const float dt = (float)fw->period_ticks / (float)fw->tick_rate_hz;
    const float t = (float)fw->tick / (float)fw->tick_rate_hz;
    const uint16_t adc_pot[2] = {s->adc_pot1, s->adc_pot2};
    traj_sample_t r;
    float q[2], delta[2], ddelta[2];
    int j;
    traj_eval(&fw->traj, t, &r);
    for (j = 0; j < 2; ++j) {
        q[j] = ((float)adc_pot[j] - fw->p.pot[j].zero_counts) * fw->p.pot[j].per_count * DEG2RAD;
        if (fw->have_prev) {
            const float omega = (q[j] - fw->prev_q[j]) / dt;
            fw->omega_f[j] += fw->alpha * (omega - fw->omega_f[j]);
        }
        fw->prev_q[j] = q[j];
        fw->q_d[j] = r.q[j];
        delta[j] = q[j] - r.q[j];
        /* delta_dot from the filtered speed and the planner's analytic q_dot_d */
        ddelta[j] = fw->omega_f[j] - r.dq[j];
        fw->s[j] = delta[j];
    }
    fw->have_prev = 1;
    if (fw->state != FW_STATE_RUN) {
        return;
    }
    ctl_pid_step(&fw->p.pid, &fw->pid, delta, ddelta, dt, fw->p.tau_max, fw->tau);
    for (j = 0; j < 2; ++j) {
        fw->duty[j] = motor_duty(&fw->p.motor, fw->tau[j], fw->omega_f[j]);
    }
    fw->enable = 3u;
}

static fw_status_t send_outputs(fw_t *fw)
{
    struct proto_msgs_telem_ref_t tr;
    struct proto_msgs_telem_ctrl_t tc;
    struct proto_msgs_command_t c;
    uint8_t buf[8];
    fw_status_t st;
    const float rad2deg = 57.29577951308232f;

    tr.tick = fw->tick_raw;
    tr.controller = fw->controller;
    tr.q_d1 = proto_msgs_telem_ref_q_d1_encode(fw->q_d[0] * rad2deg);
    tr.q_d2 = proto_msgs_telem_ref_q_d2_encode(fw->q_d[1] * rad2deg);
    tr.bad_frames = fw->bad_frames;
    (void)proto_msgs_telem_ref_pack(buf, &tr, sizeof(buf));
    st = send(fw, PROTO_MSGS_TELEM_REF_FRAME_ID, buf, PROTO_MSGS_TELEM_REF_LENGTH);

    tc.tau1 = proto_msgs_telem_ctrl_tau1_encode(fw->tau[0]);
    tc.tau2 = proto_msgs_telem_ctrl_tau2_encode(fw->tau[1]);
    tc.s1 = proto_msgs_telem_ctrl_s1_encode(fw->s[0]);
    tc.s2 = proto_msgs_telem_ctrl_s2_encode(fw->s[1]);
    (void)proto_msgs_telem_ctrl_pack(buf, &tc, sizeof(buf));
    if (send(fw, PROTO_MSGS_TELEM_CTRL_FRAME_ID, buf, PROTO_MSGS_TELEM_CTRL_LENGTH) != FW_OK) {
        st = FW_ERR_SEND;
    }

    c.tick_echo = fw->tick_raw;
    c.state = (uint8_t)fw->state;
    c.duty1 = proto_msgs_command_duty1_encode(fw->duty[0]);
    c.duty2 = proto_msgs_command_duty2_encode(fw->duty[1]);
    c.enable1 = (uint8_t)(fw->enable & 1u);
    c.enable2 = (uint8_t)((fw->enable >> 1) & 1u);
    c.faults = (uint16_t)(fw->faults & 0x3FFFu);
    (void)proto_msgs_command_pack(buf, &c, sizeof(buf));
    if (send(fw, PROTO_MSGS_COMMAND_FRAME_ID, buf, PROTO_MSGS_COMMAND_LENGTH) != FW_OK) {
        st = FW_ERR_SEND;
    }
    return st;
}

static int control_tick(const fw_t *fw) { return (fw->tick % fw->period_ticks) == 0u; }

static void try_recover(fw_t *fw)
{
    if (fw->state != FW_STATE_SAFE || (fw->faults & (uint16_t)~FW_FAULTS_SELF_CLEARING) != 0u) {
        return;
    }
    if (fw->recover_count < 255u) {
        fw->recover_count++;
    }
    if (fw->recover_count >= FW_RECOVER_FRAMES) {
        fw->faults = (uint16_t)(fw->faults & (uint16_t)~FW_FAULTS_SELF_CLEARING);
        control_reset(fw);
        fw->state = FW_STATE_RUN;
        emit(fw, FW_EV_SAFE_EXIT);
    }
}

static fw_status_t on_sensor(fw_t *fw, const uint8_t *payload, size_t len, uint32_t now_us)
{
    struct proto_msgs_sensor_t s;
    uint32_t gap;
    int j;
    if (proto_msgs_sensor_unpack(&s, payload, len) != 0) {
        return FW_ERR_LENGTH;
    }
    if (!accept_tick(fw, s.tick, now_us)) {
        return FW_OK;
    }
    gap = fw->tick - fw->last_sensor_tick;
    fw->last_sensor_tick = fw->tick;
    if (gap > timeout_ticks(fw)) {
        /* frames went missing for longer than the timeout without CLOCK
         * frames to say so: the silence happened, react now */
        enter_safe(fw, FW_FAULT_LINK_SILENCE);
    } else {
        try_recover(fw);
    }
    {
        const uint16_t pot[2] = {s.adc_pot1, s.adc_pot2};
        const uint16_t cur[2] = {s.adc_cur1, s.adc_cur2};
        const float margin = fw->p.pot_rail_margin;
        for (j = 0; j < 2; ++j) {
            const float c = (float)pot[j];
            const float amps = ((float)cur[j] - fw->p.cur[j].zero_counts) * fw->p.cur[j].per_count;
            check_plausible(fw, j, c <= margin || c >= (float)FW_ADC_MAX - margin,
                            (uint16_t)(FW_FAULT_POT1 << j));
            check_plausible(fw, 2 + j, fabsf(amps) > fw->p.current_max_a,
                            (uint16_t)(FW_FAULT_CUR1 << j));
        }
        if (s.status & 1u) {
            enter_safe(fw, FW_FAULT_DIAG1);
        }
        if (s.status & 2u) {
            enter_safe(fw, FW_FAULT_DIAG2);
        }
    }
    if (!control_tick(fw)) {
        return FW_OK;
    }
    control_step(fw, &s);
    return send_outputs(fw);
}

static fw_status_t on_clock(fw_t *fw, const uint8_t *payload, size_t len, uint32_t now_us)
{
    struct proto_msgs_clock_t c;
    if (proto_msgs_clock_unpack(&c, payload, len) != 0) {
        return FW_ERR_LENGTH;
    }
    if (!accept_tick(fw, c.tick, now_us)) {
        return FW_OK;
    }
    /* lockstep link-silence watchdog, in simulated ticks */
    if (fw->tick - fw->last_sensor_tick >= timeout_ticks(fw)) {
        enter_safe(fw, FW_FAULT_LINK_SILENCE);
    }
    if (!control_tick(fw)) {
        return FW_OK;
    }
    /* no new ADC data: the PWM holds its last value (or zero when safe) */
    return send_outputs(fw);
}

fw_status_t fw_on_message(fw_t *fw, uint16_t id, const uint8_t *payload, size_t len,
                          uint32_t now_us)
{
    fw_status_t st;
    switch (id) {
    case PROTO_MSGS_HELLO_FRAME_ID: st = on_hello(fw, payload, len); break;
    case PROTO_MSGS_PARAM_FRAME_ID: st = on_param(fw, payload, len); break;
    case PROTO_MSGS_WAYPOINT_FRAME_ID: st = on_waypoint(fw, payload, len); break;
    case PROTO_MSGS_CONFIG_FRAME_ID: st = on_config(fw, payload, len); break;
    case PROTO_MSGS_SENSOR_FRAME_ID: st = on_sensor(fw, payload, len, now_us); break;
    case PROTO_MSGS_CLOCK_FRAME_ID: st = on_clock(fw, payload, len, now_us); break;
    default: st = FW_ERR_UNKNOWN_ID; break;
    }
    if (st == FW_ERR_LENGTH || st == FW_ERR_UNKNOWN_ID) {
        fw_on_bad_frame(fw);
    } else {
        fw->bad_consecutive = 0u;
    }
    return st;
}

void fw_on_bad_frame(fw_t *fw)
{
    fw->bad_frames++;
    if (fw->bad_consecutive < 255u) {
        fw->bad_consecutive++;
    }
    if (fw->bad_consecutive >= fw->bad_frame_limit) {
        enter_safe(fw, FW_FAULT_BAD_FRAMES);
    }
}

void fw_poll(fw_t *fw, uint32_t now_us)
{
    uint32_t guard_ms;
    uint16_t fault;
    if (!fw->have_rx_us || fw->state != FW_STATE_RUN) {
        return;
    }
    if (fw->pacing == PROTO_MSGS_HELLO_PACING_REALTIME_CHOICE) {
        guard_ms = fw->link_timeout_ms;
        fault = FW_FAULT_LINK_SILENCE;
    } else {
        guard_ms = fw->link_timeout_ms > FW_LOCKSTEP_WALL_GUARD_MS ? fw->link_timeout_ms
                                                                  : FW_LOCKSTEP_WALL_GUARD_MS;
        fault = FW_FAULT_WALL_GUARD;
    }
    if ((uint32_t)(now_us - fw->last_rx_us) > guard_ms * 1000u) {
        enter_safe(fw, fault);
        /* the pins go to zero now: tell the rig without waiting for a tick */
        (void)send_outputs(fw);
    }
}

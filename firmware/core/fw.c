#include "fw.h"

#include <math.h>
#include <string.h>

#include "frame.h"
#include "fw_wire.h"
#include "gen/fw_glue.h"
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
    for (j = 0; j < FW_NJ; ++j) {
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
    for (j = 0; j < FW_NJ; ++j) {
        p->smc.k[j] = 0.1f;
        p->smc.h[j] = 0.05f;
        p->asmc.h[j] = 0.05f;
        p->asmc.ktr0[j] = 1.0f;
        p->asmc.kc0[j] = 1.0f;
        p->asmc.adapt_m[j] = 10.0f;
        p->fsmc.kp[j] = 4.2f;
        p->fsmc.ki[j] = 2.4f;
        p->fsmc.kd[j] = 0.8f;
        p->fsmc.eps_hat[j] = 3.0f;
        p->fsmc.deps_max[j] = 3.0f;
        p->fsmc.delta[j] = 0.05f;
        p->fsmc.s_scale[j] = 0.1f;
        p->fsmc.ds_scale[j] = 1.0f;
        p->model.m[j] = 2.3e-3f;
        p->model.fric_b[j] = 0.0f;
        p->model.fric_c[j] = 0.0346f;
    }
    p->asmc.k_plus = 20.0f;
    p->asmc.mu = 0.2f;
    p->asmc.gamma0 = 2.5f;
    p->asmc.gamma1 = 4.2f;
    p->asmc.alpha = 0.5f;
    p->asmc.lambda = 0.2f;
    p->asmc.eps = 0.05f;
    p->asmc.eps_s = 0.002f;
    p->asmc.ratio_tau = 0.05f;
    p->asmc.yield = 0;
    p->imp.r = 0.1f;
    p->imp.b = 3.0f;
    p->imp.c = 1500.0f;
    p->imp.k_r = 2.0f;
    p->imp.k_y = 5.0f;
    p->imp.yield = 0;
    p->imp.enable = 1;
    p->model.g1a = 0.0f;
    p->model.g1b = 0.0f;
    p->diff_mode = 0;
    p->sta_l = 300.0f;
    p->est_ko = 50.0f;
    p->est_source = 0;
    p->est_kind = 0;
    p->est_q_tau = 0.05f;
    p->est_q_acc = 1.0f;
    p->est_r = 6.5e-7f;
    p->tau_max = 0.29f;
    p->speed_filter_hz = 25.0f;
    p->pot_rail_margin = 8.0f;
    p->current_max_a = 2.0f;
    p->overcurrent_a = 0.6f;
    p->overcurrent_ms = 200.0f;
    p->ctl_joints = (1u << FW_NJ) - 1u; /* FW_JOINTS_ALL: every joint runs CONFIG.controller */
    p->interaction_limit = 0.25f;
    p->interaction_ms = 20.0f;
    for (j = 0; j < FW_NJ; ++j) {
        p->tq_nm_per_volt[j] = 1.0f;
        p->tq_max_nm[j] = 1.0f;
    }
    p->dac_zero_counts = 2048.0f;
    p->dac_volts_per_count = 20.0f / 4096.0f;
    p->ft_zero_counts = 2048.0f;
    p->ft_n_per_count = 125.0f / 2048.0f;
    p->ft_nm_per_count = 3.0f / 2048.0f;
    p->interaction_limit_n = 20.0f;
    p->deadman_ms = 20.0f;
}

/* A torque joint's D/A counts for a joint torque: the drive chain's limit, then the card's
 * volts, rounded to the nearest count inside 0..FW_DAC_MAX (docs/protocol.md "Torque drives") */
static uint16_t dac_counts(const fw_params_t *p, int j, float tau)
{
    float c;
    if (tau > p->tq_max_nm[j]) {
        tau = p->tq_max_nm[j];
    } else if (tau < -p->tq_max_nm[j]) {
        tau = -p->tq_max_nm[j];
    }
    c = p->dac_zero_counts + tau / p->tq_nm_per_volt[j] / p->dac_volts_per_count;
    if (!(c > 0.0f)) {
        return 0u; /* also NaN */
    }
    if (c >= (float)FW_DAC_MAX) {
        return (uint16_t)FW_DAC_MAX;
    }
    return (uint16_t)(c + 0.5f);
}

/* every D/A output at 0 V (its zero count) */
static void zero_dacs(fw_t *fw)
{
    int j;
    for (j = 0; j < FW_NJ; ++j) {
        fw->dac[j] = dac_counts(&fw->p, j, 0.0f);
    }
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
    fw->bad_param_id = 0xFFFFu;
    fw->bad_waypoint = 0xFFu;
    set_defaults(&fw->p);
    traj_init(&fw->traj);
    zero_dacs(fw);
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
    ctl_asmc_reset(&fw->asmc);
    int j;
    ctl_fsmc_reset(&fw->fsmc);
    imp_reset(&fw->imp);
    est_momentum_reset(&fw->est);
    for (j = 0; j < FW_NJ; ++j) {
        fw->fsmc.integral[j] = 0.0f;
        sta_reset(&fw->sta[j]);
        est_kf_reset(&fw->kf[j]);
        fw->f_hat[j] = 0.0f;
        fw->k_a[j] = 0.0f;
        fw->k_b[j] = 0.0f;
        fw->omega_f[j] = 0.0f;
        fw->duty[j] = 0.0f;
        fw->tau[j] = 0.0f;
        fw->s[j] = 0.0f;
    }
    fw->w = 1.0f;
    fw->have_prev = 0;
    fw->enable = 0u;
    zero_dacs(fw);
}

/* every output off: duties 0, every D/A at 0 V, every bridge and servo-on off */
static void zero_duties(fw_t *fw)
{
    int j;
    for (j = 0; j < FW_NJ; ++j) {
        fw->duty[j] = 0.0f;
    }
    zero_dacs(fw);
    fw->enable = 0u;
}

static void enter_safe(fw_t *fw, fw_faults_t fault)
{
    const int was_safe = (fw->state == FW_STATE_SAFE);
    fw->faults = (fw_faults_t)(fw->faults | fault);
    fw->recover_count = 0u;
    if (fw->state == FW_STATE_IDLE) {
        return; /* not armed: nothing to make safe, but the fault is reported */
    }
    fw->state = FW_STATE_SAFE;
    zero_duties(fw);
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
    fw->bad_param_id = 0xFFFFu;
    fw->bad_waypoint = 0xFFu;
    fw->state = FW_STATE_IDLE;
    fw->faults = 0u;
    fw->have_tick = 0;
    fw->have_rx_us = 0;
    /* HELLO is a reset: every parameter and the trajectory back to their defaults, so
     * that a configuration depends only on what was sent after the last HELLO */
    set_defaults(&fw->p);
    traj_init(&fw->traj);
    control_reset(fw);
    emit(fw, FW_EV_HELLO);
    memset(&id, 0, sizeof(id));
    id.protocol_version = FW_PROTOCOL_VERSION;
    id.fw_major = FW_VERSION_MAJOR;
    id.fw_minor = FW_VERSION_MINOR;
    id.fw_patch = FW_VERSION_PATCH;
    id.max_waypoints = FW_MAX_WAYPOINTS;
    id.controllers = 0x0Fu; /* bit per controller id supported: PID, SMC, ASMC, FSMC */
    id.capabilities = 0u;
    if (proto_msgs_ident_pack(buf, &id, sizeof(buf)) < 0) {
        return FW_ERR_LENGTH;
    }
    return send(fw, PROTO_MSGS_IDENT_FRAME_ID, buf, sizeof(buf));
}

static int finite_pos(float v) { return isfinite(v) && v > 0.0f; }
#if FW_DRIVE_TORQUE_MASK || FW_FT_SENSOR || FW_DEADMAN
static int in_range(float v, float lo, float hi) { return isfinite(v) && v >= lo && v <= hi; }
#endif

/* CONTROLLER_JOINTS: a whole number from 1 to 2^FW_NJ - 1, the bits of the joints under test
 * (docs/protocol.md "Joints under test"); anything else is refused */
static uint32_t joint_mask(float v, int *ok)
{
    if (!(isfinite(v) && v >= 1.0f && v <= (float)FW_JOINTS_ALL && floorf(v) == v)) {
        *ok = 0;
        return FW_JOINTS_ALL;
    }
    return (uint32_t)v;
}

static void set_param(fw_t *fw, uint16_t pid, float v)
{
    fw_params_t *p = &fw->p;
    /* a refused value is not stored (a HELLO clears the refusal, so a stored one would
     * run with the next CONFIG: found by firmware/fuzz/fuzz_fw.c) */
    const fw_params_t before = *p;
    int ok = isfinite(v);
    fw_joint_param_t kind;
    int j;
    if (fw_joint_param(pid, &kind, &j)) {
        /* a per-joint parameter (KP1 .. KPn, POT1_ZERO_COUNTS ..): its joint j, 0-based */
        switch (kind) {
        case FW_JP_KP: p->pid.kp[j] = v; break;
        case FW_JP_KI: p->pid.ki[j] = v; break;
        case FW_JP_KD: p->pid.kd[j] = v; break;
        case FW_JP_POT_ZERO_COUNTS: p->pot[j].zero_counts = v; break;
        case FW_JP_POT_DEG_PER_COUNT: p->pot[j].per_count = v; ok = ok && v != 0.0f; break;
        case FW_JP_CUR_ZERO_COUNTS: p->cur[j].zero_counts = v; break;
        case FW_JP_CUR_AMPS_PER_COUNT: p->cur[j].per_count = v; ok = ok && v != 0.0f; break;
        case FW_JP_Q_MIN_DEG: p->q_min_deg[j] = v; break;
        case FW_JP_Q_MAX_DEG: p->q_max_deg[j] = v; break;
        case FW_JP_SMC_K: p->smc.k[j] = v; break;
        case FW_JP_SMC_H: p->smc.h[j] = v; break;
        case FW_JP_ASMC_H: p->asmc.h[j] = v; ok = finite_pos(v); break;
        case FW_JP_ASMC_KTR0: p->asmc.ktr0[j] = v; break;
        case FW_JP_ASMC_KC0: p->asmc.kc0[j] = v; break;
        case FW_JP_ASMC_ADAPT_M: p->asmc.adapt_m[j] = v; break;
        case FW_JP_FSMC_KP: p->fsmc.kp[j] = v; break;
        case FW_JP_FSMC_KI: p->fsmc.ki[j] = v; break;
        case FW_JP_FSMC_KD: p->fsmc.kd[j] = v; ok = finite_pos(v); break;
        case FW_JP_FSMC_EPS_HAT: p->fsmc.eps_hat[j] = v; break;
        case FW_JP_FSMC_DEPS_MAX: p->fsmc.deps_max[j] = v; break;
        case FW_JP_FSMC_DELTA: p->fsmc.delta[j] = v; ok = finite_pos(v); break;
        case FW_JP_FSMC_S_SCALE: p->fsmc.s_scale[j] = v; ok = finite_pos(v); break;
        case FW_JP_FSMC_DS_SCALE: p->fsmc.ds_scale[j] = v; ok = finite_pos(v); break;
        case FW_JP_MODEL_M: p->model.m[j] = v; ok = finite_pos(v); break;
#if FW_DRIVE_TORQUE_MASK
        case FW_JP_TQ_NM_PER_VOLT: p->tq_nm_per_volt[j] = v; ok = finite_pos(v); break;
        case FW_JP_TQ_MAX_NM: p->tq_max_nm[j] = v; ok = finite_pos(v); break;
#endif
        case FW_JP_COUNT:
        default: ok = 0; break;
        }
    } else {
        switch (pid) {
        case PROTO_MSGS_PARAM_PARAM_ID_MOTOR_R_OHM_CHOICE: p->motor.r_ohm = v; ok = finite_pos(v); break;
        case PROTO_MSGS_PARAM_PARAM_ID_MOTOR_KT_OUT_CHOICE: p->motor.kt_out = v; ok = finite_pos(v); break;
        case PROTO_MSGS_PARAM_PARAM_ID_MOTOR_KE_OUT_CHOICE: p->motor.ke_out = v; break;
        case PROTO_MSGS_PARAM_PARAM_ID_SUPPLY_V_CHOICE: p->motor.supply_v = v; ok = finite_pos(v); break;
        case PROTO_MSGS_PARAM_PARAM_ID_TAU_MAX_CHOICE: p->tau_max = v; ok = finite_pos(v); break;
        case PROTO_MSGS_PARAM_PARAM_ID_DUTY_MAX_CHOICE: p->motor.duty_max = v; ok = finite_pos(v) && v <= 1.0f; break;
        case PROTO_MSGS_PARAM_PARAM_ID_BACKEMF_COMP_CHOICE: p->motor.backemf_comp = v != 0.0f; break;
        case PROTO_MSGS_PARAM_PARAM_ID_SPEED_FILTER_HZ_CHOICE: p->speed_filter_hz = v; ok = finite_pos(v); break;
        case PROTO_MSGS_PARAM_PARAM_ID_TRAJ_STEEPNESS_CHOICE: fw->traj.steepness = v; ok = finite_pos(v); break;
        case PROTO_MSGS_PARAM_PARAM_ID_TRAJ_SHAPE_CHOICE: fw->traj.shape = v != 0.0f; break;
        case PROTO_MSGS_PARAM_PARAM_ID_POT_RAIL_MARGIN_CHOICE: p->pot_rail_margin = v; break;
        case PROTO_MSGS_PARAM_PARAM_ID_CURRENT_MAX_A_CHOICE: p->current_max_a = v; ok = finite_pos(v); break;
        case PROTO_MSGS_PARAM_PARAM_ID_OVERCURRENT_A_CHOICE: p->overcurrent_a = v; ok = finite_pos(v); break;
        case PROTO_MSGS_PARAM_PARAM_ID_OVERCURRENT_MS_CHOICE: p->overcurrent_ms = v; ok = finite_pos(v); break;
        case PROTO_MSGS_PARAM_PARAM_ID_INTERACTION_LIMIT_NM_CHOICE: p->interaction_limit = v; ok = finite_pos(v); break;
        case PROTO_MSGS_PARAM_PARAM_ID_INTERACTION_MS_CHOICE: p->interaction_ms = v; ok = ok && v >= 0.0f; break;
        case PROTO_MSGS_PARAM_PARAM_ID_ASMC_KPLUS_CHOICE: p->asmc.k_plus = v; break;
        case PROTO_MSGS_PARAM_PARAM_ID_ASMC_MU_CHOICE: p->asmc.mu = v; break;
        case PROTO_MSGS_PARAM_PARAM_ID_ASMC_GAMMA0_CHOICE: p->asmc.gamma0 = v; break;
        case PROTO_MSGS_PARAM_PARAM_ID_ASMC_GAMMA1_CHOICE: p->asmc.gamma1 = v; break;
        case PROTO_MSGS_PARAM_PARAM_ID_ASMC_ALPHA_CHOICE: p->asmc.alpha = v; break;
        case PROTO_MSGS_PARAM_PARAM_ID_ASMC_LAMBDA_CHOICE: p->asmc.lambda = v; break;
        case PROTO_MSGS_PARAM_PARAM_ID_ASMC_EPS_CHOICE: p->asmc.eps = v; ok = ok && v >= 0.0f; break;
        case PROTO_MSGS_PARAM_PARAM_ID_ASMC_EPS_S_CHOICE: p->asmc.eps_s = v; ok = finite_pos(v); break;
        case PROTO_MSGS_PARAM_PARAM_ID_ASMC_RATIO_TAU_CHOICE: p->asmc.ratio_tau = v; ok = ok && v >= 0.0f; break;
        case PROTO_MSGS_PARAM_PARAM_ID_ASMC_YIELD_CHOICE:
            p->asmc.yield = v != 0.0f;
            p->imp.yield = p->asmc.yield;
            break;
        case PROTO_MSGS_PARAM_PARAM_ID_IMP_R_CHOICE: p->imp.r = v; break;
        case PROTO_MSGS_PARAM_PARAM_ID_IMP_B_CHOICE: p->imp.b = v; break;
        case PROTO_MSGS_PARAM_PARAM_ID_IMP_C_CHOICE: p->imp.c = v; break;
        case PROTO_MSGS_PARAM_PARAM_ID_IMP_KR_CHOICE: p->imp.k_r = v; break;
        case PROTO_MSGS_PARAM_PARAM_ID_IMP_KY_CHOICE: p->imp.k_y = v; break;
        case PROTO_MSGS_PARAM_PARAM_ID_IMP_ENABLE_CHOICE: p->imp.enable = v != 0.0f; break;
        case PROTO_MSGS_PARAM_PARAM_ID_MODEL_G1_A_CHOICE: p->model.g1a = v; break;
        case PROTO_MSGS_PARAM_PARAM_ID_MODEL_G1_B_CHOICE: p->model.g1b = v; break;
        case PROTO_MSGS_PARAM_PARAM_ID_MODEL_FRIC_B_CHOICE:
            for (j = 0; j < FW_NJ; ++j) {
                p->model.fric_b[j] = v; /* one value for every joint */
            }
            break;
        case PROTO_MSGS_PARAM_PARAM_ID_MODEL_FRIC_C_CHOICE:
            for (j = 0; j < FW_NJ; ++j) {
                p->model.fric_c[j] = v;
            }
            break;
        case PROTO_MSGS_PARAM_PARAM_ID_DIFF_MODE_CHOICE: p->diff_mode = v != 0.0f; break;
        case PROTO_MSGS_PARAM_PARAM_ID_STA_L_CHOICE: p->sta_l = v; ok = finite_pos(v); break;
        case PROTO_MSGS_PARAM_PARAM_ID_EST_KO_CHOICE: p->est_ko = v; ok = finite_pos(v); break;
        case PROTO_MSGS_PARAM_PARAM_ID_EST_SOURCE_CHOICE: p->est_source = v != 0.0f; break;
        case PROTO_MSGS_PARAM_PARAM_ID_EST_KIND_CHOICE: p->est_kind = v != 0.0f; break;
        case PROTO_MSGS_PARAM_PARAM_ID_EST_Q_TAU_CHOICE: p->est_q_tau = v; ok = finite_pos(v); break;
        case PROTO_MSGS_PARAM_PARAM_ID_EST_Q_ACC_CHOICE: p->est_q_acc = v; ok = ok && v >= 0.0f; break;
        case PROTO_MSGS_PARAM_PARAM_ID_EST_R_CHOICE: p->est_r = v; ok = finite_pos(v); break;
        case PROTO_MSGS_PARAM_PARAM_ID_CONTROLLER_JOINTS_CHOICE: p->ctl_joints = joint_mask(v, &ok); break;
#if FW_DRIVE_TORQUE_MASK
        case PROTO_MSGS_PARAM_PARAM_ID_DAC_ZERO_COUNTS_CHOICE: p->dac_zero_counts = v; ok = in_range(v, 0.0f, (float)FW_DAC_MAX); break;
        case PROTO_MSGS_PARAM_PARAM_ID_DAC_VOLTS_PER_COUNT_CHOICE: p->dac_volts_per_count = v; ok = finite_pos(v); break;
#endif
#if FW_FT_SENSOR
        case PROTO_MSGS_PARAM_PARAM_ID_FT_ZERO_COUNTS_CHOICE: p->ft_zero_counts = v; ok = in_range(v, 0.0f, (float)FW_ADC_MAX); break;
        case PROTO_MSGS_PARAM_PARAM_ID_FT_N_PER_COUNT_CHOICE: p->ft_n_per_count = v; ok = finite_pos(v); break;
        case PROTO_MSGS_PARAM_PARAM_ID_FT_NM_PER_COUNT_CHOICE: p->ft_nm_per_count = v; ok = finite_pos(v); break;
        case PROTO_MSGS_PARAM_PARAM_ID_INTERACTION_LIMIT_N_CHOICE: p->interaction_limit_n = v; ok = finite_pos(v); break;
#endif
#if FW_DEADMAN
        case PROTO_MSGS_PARAM_PARAM_ID_DEADMAN_MS_CHOICE: p->deadman_ms = v; ok = in_range(v, 0.0f, 1000.0f); break;
#endif
        default: ok = 0; break;
        }
    }
    if (!ok) {
        *p = before;
        if (!fw->params_invalid) {
            fw->bad_param_id = pid;
        }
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
    float q[FW_NJ];
    int j;
    if (proto_msgs_waypoint_unpack(&m, payload, len) != 0) {
        return FW_ERR_LENGTH;
    }
    fw_waypoint_q_deg(&m, q);
    for (j = 0; j < FW_NJ; ++j) {
        q[j] *= DEG2RAD;
    }
    if (traj_set_waypoint(&fw->traj, m.index, proto_msgs_waypoint_t_decode(m.t), q) != 0) {
        if (fw->bad_waypoint == 0xFFu) {
            fw->bad_waypoint = m.index;
        }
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
    if (c.controller > (uint8_t)FW_CTL_FSMC) {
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
    a.bad_param_id = fw->bad_param_id;
    a.bad_waypoint = fw->bad_waypoint;
    a.reserved = 0u;
    if (a.result == PROTO_MSGS_CONFIG_ACK_RESULT_OK_CHOICE && c.controller == (uint8_t)FW_CTL_ASMC &&
        fw->p.ctl_joints != FW_JOINTS_ALL) {
        /* the ASMC couples the joints (S / |S|, [GV2019] eq. 19-24) and shapes every joint's
         * reference: it runs on every joint or not at all */
        a.result = PROTO_MSGS_CONFIG_ACK_RESULT_BAD_PARAM_VALUE_CHOICE;
        a.bad_param_id = PROTO_MSGS_PARAM_PARAM_ID_CONTROLLER_JOINTS_CHOICE;
    }
    if (a.result == PROTO_MSGS_CONFIG_ACK_RESULT_OK_CHOICE) {
        const float dt = (float)c.control_period_ticks / (float)fw->tick_rate_hz;
        fw->controller = c.controller;
        fw->period_ticks = c.control_period_ticks;
        fw->link_timeout_ms = c.link_timeout_ms ? c.link_timeout_ms : 1u;
        fw->bad_frame_limit = c.bad_frame_limit ? c.bad_frame_limit : 1u;
        fw->telemetry_level = c.telemetry_level;
        fw->traj.n = c.n_waypoints;
        /* first-order low-pass, exact discretisation: a = 1 - exp(-2 pi fc dt) */
        fw->alpha = 1.0f - expf(-6.2831853f * fw->p.speed_filter_hz * dt);
        int j;
        for (j = 0; j < FW_NJ; ++j) {
            est_kf_params(&fw->kfp[j], fw->p.model.m[j], dt, fw->p.est_r, fw->p.est_q_tau, fw->p.est_q_acc);
        }
        control_reset(fw);
        fw->faults = 0u;
        memset(fw->implausible, 0, sizeof(fw->implausible));
        memset(fw->overcurrent_ticks, 0, sizeof(fw->overcurrent_ticks));
        memset(fw->overcurrent_quiet, 0, sizeof(fw->overcurrent_quiet));
        memset(fw->interaction_ticks, 0, sizeof(fw->interaction_ticks));
        fw->ft_over_ticks = 0u;
        fw->deadman_released = 0u;
        fw->have_tick = 0;
        /* the wall-clock watchdog starts at the first SENSOR or CLOCK after CONFIG,
         * not at CONFIG: the rig may take a while to start its simulation */
        fw->have_rx_us = 0;
        fw->state = c.start ? FW_STATE_RUN : FW_STATE_IDLE;
        emit(fw, FW_EV_CONFIG_OK);
    } else {
        /* not armed: the bridges go off too (a CONFIG refused mid-run kept them driving,
         * unguarded: found by firmware/fuzz/fuzz_fw.c) */
        fw->state = FW_STATE_IDLE;
        zero_duties(fw);
        emit(fw, FW_EV_CONFIG_REJECTED);
    }
    if (proto_msgs_config_ack_pack(buf, &a, sizeof(buf)) < 0) {
        return FW_ERR_LENGTH;
    }
    return send(fw, PROTO_MSGS_CONFIG_ACK_FRAME_ID, buf, sizeof(buf));
}

/* ---- the tick ------------------------------------------------------------- */

static void set_tick(fw_t *fw, uint32_t tick)
{
    fw->tick = tick;
    fw->tick_raw = (uint16_t)(tick & 0x0FFFu);
}

/* The first SENSOR/CLOCK after CONFIG sets the clock (the rig starts at tick 0). */
static void first_tick(fw_t *fw, uint32_t tick)
{
    fw->have_tick = 1;
    set_tick(fw, tick);
    fw->t0 = tick;
    fw->last_sensor_tick = tick;
}

/* SENSOR: unwraps the 12-bit tick against the clock. Returns 1 for a new tick,
 * 0 for a duplicate or an older (reordered) one, which are counted and
 * otherwise ignored. */
static int advance_tick(fw_t *fw, uint16_t raw)
{
    uint16_t delta;
    if (!fw->have_tick) {
        first_tick(fw, raw);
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
    set_tick(fw, fw->tick + delta);
    return 1;
}

/* CLOCK: the full-width tick sets the clock, whatever the silence before it
 * (a 12-bit counter alone wraps after 4096 ticks). 0 for a duplicate or older tick. */
static int advance_tick_full(fw_t *fw, uint32_t full)
{
    int32_t delta;
    if (!fw->have_tick) {
        first_tick(fw, full);
        return 1;
    }
    delta = (int32_t)(full - fw->tick);
    if (delta == 0) {
        fw->duplicates++;
        return 0;
    }
    if (delta < 0) {
        fw->stale++;
        return 0;
    }
    set_tick(fw, full);
    return 1;
}

static void heard(fw_t *fw, uint32_t now_us)
{
    fw->have_rx_us = 1;
    fw->last_rx_us = now_us;
}

/* A SENSOR frame: advance the clock; 0 for a duplicate or stale tick. */
static int accept_tick(fw_t *fw, uint16_t raw, uint32_t now_us)
{
    if (!advance_tick(fw, raw)) {
        return 0;
    }
    heard(fw, now_us);
    return 1;
}

static uint32_t timeout_ticks(const fw_t *fw)
{
    uint32_t t = (uint32_t)fw->link_timeout_ms * fw->tick_rate_hz / 1000u;
    return t ? t : 1u;
}

static void check_plausible(fw_t *fw, int idx, int bad, fw_faults_t fault)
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

/* [GV2019] eq. 49-50 on every joint: out's tau, and s = the error q - q_d */
static void pid_step(fw_t *fw, const ctl_in_t *in, float dt, ctl_out_t *out)
{
    float delta[FW_NJ];
    int j;
    for (j = 0; j < FW_NJ; ++j) {
        delta[j] = in->q[j] - in->qd[j];
    }
    ctl_pid_step(&fw->p.pid, &fw->pid, delta, in->ddelta, dt, fw->p.tau_max, out->tau);
    for (j = 0; j < FW_NJ; ++j) {
        out->s[j] = delta[j];
        out->k_a[j] = out->k_b[j] = 0.0f;
    }
}

static void control_step(fw_t *fw, const uint16_t adc_pot[FW_NJ], const uint16_t adc_cur[FW_NJ])
{
    const float dt = (float)fw->period_ticks / (float)fw->tick_rate_hz;
    const float t = (float)(fw->tick - fw->t0) / (float)fw->tick_rate_hz;
    const fw_params_t *p = &fw->p;
    traj_sample_t r;
    ctl_in_t in;
    ctl_out_t out;
    float tau_m[FW_NJ];
    int j;
    traj_eval(&fw->traj, t, &r);
    for (j = 0; j < FW_NJ; ++j) {
        const float amps = ((float)adc_cur[j] - p->cur[j].zero_counts) * p->cur[j].per_count;
        in.q[j] = ((float)adc_pot[j] - p->pot[j].zero_counts) * p->pot[j].per_count * DEG2RAD;
        if (fw->implausible[j] > 0u && fw->have_prev) {
            /* an implausible pot sample (SR-1, still debouncing) is not an angle: hold the
             * last plausible one, so that a glitch shorter than the debounce does not reach
             * the speed estimate, the observer (SR-6) or the controller */
            in.q[j] = fw->prev_q[j];
        }
        if (fw->have_prev) {
            const float omega = (in.q[j] - fw->prev_q[j]) / dt;
            fw->omega_f[j] += fw->alpha * (omega - fw->omega_f[j]);
        }
        fw->prev_q[j] = in.q[j];
        in.dq[j] = fw->omega_f[j];
        /* the motor torque the observer balances: measured (Kt_out I) or commanded (a torque
         * drive has no current sensor: always its command) */
        tau_m[j] = (p->est_source || FW_DRIVE_TORQUE(j)) ? fw->tau[j] : p->motor.kt_out * amps;
    }
    fw->have_prev = 1;
    in.dt = dt;

    /* interaction torque (the momentum observer or the Kalman filter) and weighting ([GV2019] eq. 5-6) */
    if (p->est_kind) { /* only the estimator chosen at CONFIG runs */
        float g[FW_NJ];
        model_gravity(&p->model, in.q, g);
        for (j = 0; j < FW_NJ; ++j) {
            est_kf_step(&fw->kf[j], &fw->kfp[j], in.q[j]);
            /* the input over the next step: motor torque, gravity, nominal friction */
            fw->kf[j].u = tau_m[j] + g[j] - model_friction(&p->model, j, fw->kf[j].x[1]);
            fw->f_hat[j] = in.f_hat[j] = fw->kf[j].x[2];
        }
    } else {
        est_momentum_step(&fw->est, &p->model, p->est_ko, in.q, in.dq, tau_m, dt);
        for (j = 0; j < FW_NJ; ++j) {
            fw->f_hat[j] = in.f_hat[j] = fw->est.r[j];
        }
    }
    /* SR-6 the device must not force the patient beyond the physician's limit: from the observer's
     * estimate here, from the F/T sensor's measured force in on_sensor on a device that has one */
    for (j = 0; j < FW_NJ && !FW_FT_SENSOR; ++j) {
        if (fabsf(in.f_hat[j]) > p->interaction_limit) {
            fw->interaction_ticks[j] += fw->period_ticks;
            if ((float)fw->interaction_ticks[j] * 1000.0f / (float)fw->tick_rate_hz >= p->interaction_ms) {
                enter_safe(fw, FW_FAULT_INTERACTION);
            }
        } else {
            fw->interaction_ticks[j] = 0u;
        }
    }
    fw->w = (fw->controller == FW_CTL_ASMC) ? imp_weight(&p->imp, in.f_hat) : 1.0f;
    in.w = fw->w;

    /* desired trajectory: the plan, shaped by eq. 7 under the impedance controller */
    if (fw->controller == FW_CTL_ASMC) {
        imp_shape(&p->imp, &fw->imp, fw->w, r.q, r.dq, r.ddq, in.q, in.dq, dt);
        for (j = 0; j < FW_NJ; ++j) {
            in.qd[j] = fw->imp.qd[j];
            in.dqd[j] = fw->imp.dqd[j];
            in.ddqd[j] = fw->imp.ddqd[j];
        }
    } else {
        for (j = 0; j < FW_NJ; ++j) {
            in.qd[j] = r.q[j];
            in.dqd[j] = r.dq[j];
            in.ddqd[j] = r.ddq[j];
        }
    }
    for (j = 0; j < FW_NJ; ++j) {
        fw->q_d[j] = in.qd[j];
        /* delta_b: [GV2019] eq. 44-48 (STA on delta_a) or the filtered speed minus dq_d */
        in.ddelta[j] = p->diff_mode ? sta_step(&fw->sta[j], in.q[j] - in.qd[j], p->sta_l, dt)
                                    : in.dq[j] - in.dqd[j];
    }
    if (fw->state != FW_STATE_RUN) {
        return;
    }
    switch ((fw_controller_t)fw->controller) {
    case FW_CTL_SMC: ctl_smc_step(&p->smc, &in, &out); break;
    case FW_CTL_ASMC: ctl_asmc_step(&p->asmc, &p->model, &fw->asmc, &in, &out); break;
    case FW_CTL_FSMC: ctl_fsmc_step(&p->fsmc, &p->model, &fw->fsmc, &in, &out); break;
    case FW_CTL_PID:
    default: pid_step(fw, &in, dt, &out); break;
    }
    if (fw->controller != (uint8_t)FW_CTL_PID && p->ctl_joints != FW_JOINTS_ALL) {
        /* the joints not under test hold their reference: the PID's torque, with their gains */
        ctl_out_t hold;
        pid_step(fw, &in, dt, &hold);
        for (j = 0; j < FW_NJ; ++j) {
            if ((p->ctl_joints >> (unsigned)j) & 1u) {
                fw->pid.integral[j] = 0.0f; /* the PID does not run on a joint under test */
            } else {
                out.tau[j] = hold.tau[j];
                out.s[j] = hold.s[j];
                out.k_a[j] = out.k_b[j] = 0.0f;
            }
        }
    }
    for (j = 0; j < FW_NJ; ++j) {
        float tau = out.tau[j];
        if (tau > p->tau_max) {
            tau = p->tau_max;
        } else if (tau < -p->tau_max) {
            tau = -p->tau_max;
        }
        fw->tau[j] = tau;
        fw->s[j] = out.s[j];
        fw->k_a[j] = out.k_a[j];
        fw->k_b[j] = out.k_b[j];
        if (FW_DRIVE_TORQUE(j)) {
            fw->duty[j] = 0.0f;
            fw->dac[j] = dac_counts(p, j, tau); /* the drive in torque mode: a torque reference */
        } else {
            fw->duty[j] = motor_duty(&p->motor, tau, in.dq[j]);
        }
    }
    fw->enable = FW_ENABLE_ALL;
}

static fw_status_t send_outputs(fw_t *fw)
{
    struct proto_msgs_telem_ref_t tr;
    struct proto_msgs_telem_ctrl_t tc;
    struct proto_msgs_command_t c;
    uint8_t buf[FRAME_MAX_PAYLOAD];
    fw_status_t st;
    const float rad2deg = 57.29577951308232f;
    float q_d_deg[FW_NJ];
    int j;

    for (j = 0; j < FW_NJ; ++j) {
        q_d_deg[j] = fw->q_d[j] * rad2deg;
    }
    tr.tick = fw->tick_raw;
    tr.controller = fw->controller;
    fw_pack_telem_ref(&tr, q_d_deg);
    tr.bad_frames = fw->bad_frames;
    (void)proto_msgs_telem_ref_pack(buf, &tr, sizeof(buf));
    st = send(fw, PROTO_MSGS_TELEM_REF_FRAME_ID, buf, PROTO_MSGS_TELEM_REF_LENGTH);

    fw_pack_telem_ctrl(&tc, fw->tau, fw->s);
    (void)proto_msgs_telem_ctrl_pack(buf, &tc, sizeof(buf));
    if (send(fw, PROTO_MSGS_TELEM_CTRL_FRAME_ID, buf, PROTO_MSGS_TELEM_CTRL_LENGTH) != FW_OK) {
        st = FW_ERR_SEND;
    }

    if (fw->telemetry_level >= 1u) {
        struct proto_msgs_telem_gain_t tg;
        struct proto_msgs_telem_imp_t ti;
        fw_pack_telem_gain(&tg, fw->k_a, fw->k_b);
        (void)proto_msgs_telem_gain_pack(buf, &tg, sizeof(buf));
        if (send(fw, PROTO_MSGS_TELEM_GAIN_FRAME_ID, buf, PROTO_MSGS_TELEM_GAIN_LENGTH) != FW_OK) {
            st = FW_ERR_SEND;
        }
        ti.w = FW_ENC_U16(telem_imp_w, fw->w);
        fw_pack_telem_imp(&ti, fw->f_hat);
        ti.ddelta_src = (uint8_t)fw->p.diff_mode;
        ti.held = (uint8_t)(FW_JOINTS_ALL & ~fw->p.ctl_joints); /* 0: none held */
        (void)proto_msgs_telem_imp_pack(buf, &ti, sizeof(buf));
        if (send(fw, PROTO_MSGS_TELEM_IMP_FRAME_ID, buf, PROTO_MSGS_TELEM_IMP_LENGTH) != FW_OK) {
            st = FW_ERR_SEND;
        }
    }

    c.tick_echo = fw->tick_raw;
    c.state = (uint8_t)fw->state;
#if FW_DRIVE_TORQUE_MASK
    fw_pack_command_dac(&c, fw->duty, fw->dac, fw->enable, fw->faults);
#else
    fw_pack_command(&c, fw->duty, fw->enable, fw->faults);
#endif
    (void)proto_msgs_command_pack(buf, &c, sizeof(buf));
    if (send(fw, PROTO_MSGS_COMMAND_FRAME_ID, buf, PROTO_MSGS_COMMAND_LENGTH) != FW_OK) {
        st = FW_ERR_SEND;
    }
    return st;
}

static int control_tick(const fw_t *fw) { return ((fw->tick - fw->t0) % fw->period_ticks) == 0u; }

static void try_recover(fw_t *fw)
{
    if (fw->state != FW_STATE_SAFE || (fw->faults & (fw_faults_t)~FW_FAULTS_SELF_CLEARING) != 0u) {
        return;
    }
    if (fw->recover_count < 255u) {
        fw->recover_count++;
    }
    if (fw->recover_count >= FW_RECOVER_FRAMES) {
        fw->faults = (fw_faults_t)(fw->faults & (fw_faults_t)~FW_FAULTS_SELF_CLEARING);
        control_reset(fw);
        fw->state = FW_STATE_RUN;
        emit(fw, FW_EV_SAFE_EXIT);
    }
}

#if FW_FT_SENSOR
/* SR-6 with the F/T sensor: the handle's measured force |F| above INTERACTION_LIMIT_N for
 * INTERACTION_MS -> SAFE (INTERACTION), timed from the first sample above the limit; a sample at
 * or below it restarts the timer */
static void check_ft(fw_t *fw, const struct proto_msgs_sensor_t *s, uint32_t gap)
{
    uint16_t raw[6];
    float f2 = 0.0f;
    int k;
    fw_sensor_ft(s, raw);
    for (k = 0; k < 6; ++k) {
        const float per = k < 3 ? fw->p.ft_n_per_count : fw->p.ft_nm_per_count;
        fw->ft[k] = ((float)raw[k] - fw->p.ft_zero_counts) * per;
        if (k < 3) {
            f2 += fw->ft[k] * fw->ft[k];
        }
    }
    if (f2 > fw->p.interaction_limit_n * fw->p.interaction_limit_n) {
        fw->ft_over_ticks += fw->ft_over_ticks ? gap : 1u;
        if ((float)fw->ft_over_ticks * 1000.0f / (float)fw->tick_rate_hz >= fw->p.interaction_ms) {
            enter_safe(fw, FW_FAULT_INTERACTION);
        }
    } else {
        fw->ft_over_ticks = 0u;
    }
}
#endif

#if FW_DEADMAN
/* The dead-man button: read released (0) on DEADMAN_MS worth of consecutive SENSORs -> SAFE
 * (DEADMAN, latched), counted in samples as SR-6 counts its (at 1 kHz and 10 ms: on the 10th
 * released sample); pressing it again before then restarts the debounce */
static void check_deadman(fw_t *fw, const struct proto_msgs_sensor_t *s)
{
    if (fw_sensor_deadman(s)) {
        fw->deadman_released = 0u;
        return;
    }
    if (!fw->deadman_released) {
        fw->deadman_released = 1u;
        fw->deadman_since = fw->tick;
    }
    if ((float)(fw->tick - fw->deadman_since + 1u) * 1000.0f / (float)fw->tick_rate_hz >= fw->p.deadman_ms) {
        enter_safe(fw, FW_FAULT_DEADMAN);
    }
}
#endif

static fw_status_t on_sensor(fw_t *fw, const uint8_t *payload, size_t len, uint32_t now_us)
{
    struct proto_msgs_sensor_t s;
    uint16_t pot[FW_NJ];
    uint16_t cur[FW_NJ];
    uint32_t gap;
    int j;
    if (proto_msgs_sensor_unpack(&s, payload, len) != 0) {
        return FW_ERR_LENGTH;
    }
    if (fw->state == FW_STATE_IDLE) {
        return FW_OK; /* not configured (or start = 0): a valid frame, ignored, not answered */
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
    fw_sensor_adc(&s, pot, cur);
    {
        const float margin = fw->p.pot_rail_margin;
        for (j = 0; j < FW_NJ; ++j) {
            const float c = (float)pot[j];
            const float amps = ((float)cur[j] - fw->p.cur[j].zero_counts) * fw->p.cur[j].per_count;
            check_plausible(fw, j, c <= margin || c >= (float)FW_ADC_MAX - margin, FW_FAULT_POT(j));
            if (!FW_DRIVE_TORQUE(j)) {
                /* SR-1's current sensor and SR-2: a pwm joint's (a torque drive has neither) */
                check_plausible(fw, FW_NJ + j, fabsf(amps) > fw->p.current_max_a, FW_FAULT_CUR(j));
            }
            /* SR-2 sustained overcurrent: |I| above the limit for overcurrent_ms, timed from
             * the first sample above it. The timer restarts only after
             * FW_OVERCURRENT_RELEASE_MS with every sample at or below the limit: the sensor's
             * 12 mA counts and its noise put samples below the limit while the true current
             * is just above it, and a timer that restarts (or counts down) on them runs late
             * (docs/safety.md) */
            if (FW_DRIVE_TORQUE(j)) {
                /* no current sensor */
            } else if (fabsf(amps) > fw->p.overcurrent_a) {
                fw->overcurrent_ticks[j] += fw->overcurrent_ticks[j] ? gap : 1u;
                fw->overcurrent_quiet[j] = 0u;
            } else if (fw->overcurrent_ticks[j] > 0u) {
                fw->overcurrent_ticks[j] += gap;
                fw->overcurrent_quiet[j] += gap;
                if (fw->overcurrent_quiet[j] * 1000u >= FW_OVERCURRENT_RELEASE_MS * fw->tick_rate_hz) {
                    fw->overcurrent_ticks[j] = 0u;
                    fw->overcurrent_quiet[j] = 0u;
                }
            }
            if (fw->overcurrent_ticks[j] > 0u &&
                (float)fw->overcurrent_ticks[j] * 1000.0f / (float)fw->tick_rate_hz >= fw->p.overcurrent_ms) {
                enter_safe(fw, FW_FAULT_OVERCURRENT);
            }
            /* SR-5 joint beyond its software limit (a plausible reading, else SR-1 acts) */
            if (c > margin && c < (float)FW_ADC_MAX - margin) {
                const float deg = (c - fw->p.pot[j].zero_counts) * fw->p.pot[j].per_count;
                if (deg < fw->p.q_min_deg[j] || deg > fw->p.q_max_deg[j]) {
                    enter_safe(fw, FW_FAULT_JOINT_LIMIT);
                }
            }
        }
        for (j = 0; j < FW_NJ; ++j) {
            /* a torque joint's status bit is reserved: it has no H-bridge */
            if (!FW_DRIVE_TORQUE(j) && (((unsigned)s.status >> (unsigned)j) & 1u) != 0u) {
                enter_safe(fw, FW_FAULT_DIAG(j));
            }
        }
    }
#if FW_FT_SENSOR
    check_ft(fw, &s, gap);
#endif
#if FW_DEADMAN
    check_deadman(fw, &s);
#endif
    if (!control_tick(fw)) {
        return FW_OK;
    }
    control_step(fw, pot, cur);
    return send_outputs(fw);
}

static fw_status_t on_clock(fw_t *fw, const uint8_t *payload, size_t len, uint32_t now_us)
{
    struct proto_msgs_clock_t c;
    if (proto_msgs_clock_unpack(&c, payload, len) != 0) {
        return FW_ERR_LENGTH;
    }
    if (fw->state == FW_STATE_IDLE) {
        return FW_OK;
    }
    if (c.reason == PROTO_MSGS_CLOCK_REASON_RESYNC_CHOICE) {
        /* re-anchors the clock after a silence and is not answered: the SENSOR of
         * tick_full that follows advances the clock by one tick and is processed */
        if (c.tick_full == 0u) {
            return FW_OK;
        }
        if (!fw->have_tick || (int32_t)(c.tick_full - 1u - fw->tick) > 0) {
            if (!fw->have_tick) {
                first_tick(fw, c.tick_full - 1u);
                fw->t0 = c.tick_full;
            } else {
                set_tick(fw, c.tick_full - 1u);
            }
        }
        heard(fw, now_us);
        return FW_OK;
    }
    if (!advance_tick_full(fw, c.tick_full)) {
        return FW_OK;
    }
    heard(fw, now_us);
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

/* The DBC length of each message the firmware takes, 0 for any other id. */
static size_t rx_length(uint16_t id)
{
    switch (id) {
    case PROTO_MSGS_HELLO_FRAME_ID: return PROTO_MSGS_HELLO_LENGTH;
    case PROTO_MSGS_PARAM_FRAME_ID: return PROTO_MSGS_PARAM_LENGTH;
    case PROTO_MSGS_WAYPOINT_FRAME_ID: return PROTO_MSGS_WAYPOINT_LENGTH;
    case PROTO_MSGS_CONFIG_FRAME_ID: return PROTO_MSGS_CONFIG_LENGTH;
    case PROTO_MSGS_SENSOR_FRAME_ID: return PROTO_MSGS_SENSOR_LENGTH;
    case PROTO_MSGS_CLOCK_FRAME_ID: return PROTO_MSGS_CLOCK_LENGTH;
    default: return 0u;
    }
}

fw_status_t fw_on_message(fw_t *fw, uint16_t id, const uint8_t *payload, size_t len,
                          uint32_t now_us)
{
    fw_status_t st;
    /* exactly the DBC length (docs/protocol.md): the generated unpackers refuse only a
     * short payload, so a long one was taken as good */
    if (rx_length(id) != 0u && len != rx_length(id)) {
        fw_on_bad_frame(fw);
        return FW_ERR_LENGTH;
    }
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
    fw_faults_t fault;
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

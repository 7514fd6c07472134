/*
 * The firmware core: one state struct, driven only by messages and by the
 * time the port passes in. No allocation, no globals.
 *
 * HIL rule (docs/protocol.md): the rig owns the clock. SENSOR and CLOCK
 * frames carry the 12-bit tick; the core unwraps it and that counter is
 * its time. Control runs on ticks where (tick - t0) % control_period == 0
 * and each such tick is answered with TELEM_REF, TELEM_CTRL, COMMAND.
 */
#ifndef FW_H
#define FW_H

#include <stddef.h>
#include <stdint.h>

#include "ctl.h"
#include "ctl_asmc.h"
#include "ctl_fsmc.h"
#include "ctl_pid.h"
#include "ctl_smc.h"
#include "diff_sta.h"
#include "est_kf.h"
#include "est_momentum.h"
#include "fw_config.h"
#include "hal.h"
#include "impedance.h"
#include "model.h"
#include "motor.h"
#include "traj.h"

typedef enum { FW_STATE_IDLE = 0, FW_STATE_RUN = 1, FW_STATE_SAFE = 2 } fw_state_t;

/* COMMAND.faults bits (docs/protocol.md): the link, then one bit per joint j (0-based) for its
 * potentiometer, its current sensor and its H-bridge DIAG, then the device-wide reactions. For
 * the orthosis (FW_NJ 2): POT1 bit 2, POT2 3, CUR1 4, CUR2 5, DIAG1 6, DIAG2 7, WALL_GUARD 8,
 * OVERCURRENT 9, JOINT_LIMIT 10, INTERACTION 11 (firmware_link/devicecat.py fault_names). */
#define FW_FAULT_LINK_SILENCE ((fw_faults_t)(1u << 0))
#define FW_FAULT_BAD_FRAMES ((fw_faults_t)(1u << 1))
#define FW_FAULT_POT(j) ((fw_faults_t)(1u << (2 + (j))))
#define FW_FAULT_CUR(j) ((fw_faults_t)(1u << (2 + FW_NJ + (j))))
#define FW_FAULT_DIAG(j) ((fw_faults_t)(1u << (2 + 2 * FW_NJ + (j))))
#define FW_FAULT_WALL_GUARD ((fw_faults_t)(1u << (2 + 3 * FW_NJ)))
#define FW_FAULT_OVERCURRENT ((fw_faults_t)(1u << (3 + 3 * FW_NJ)))
#define FW_FAULT_JOINT_LIMIT ((fw_faults_t)(1u << (4 + 3 * FW_NJ)))
#define FW_FAULT_INTERACTION ((fw_faults_t)(1u << (5 + 3 * FW_NJ)))
/* The dead-man button released for DEADMAN_MS (a device with one: FW_DEADMAN). Latched: it clears
 * only with a new CONFIG (or HELLO), never by pressing the button again (docs/protocol.md). */
#if FW_DEADMAN
#define FW_FAULT_DEADMAN ((fw_faults_t)(1u << FW_FAULT_DEADMAN_BIT))
#endif
/* Faults that clear by themselves once good SENSOR frames resume. */
#define FW_FAULTS_SELF_CLEARING ((fw_faults_t)(FW_FAULT_LINK_SILENCE | FW_FAULT_BAD_FRAMES | FW_FAULT_WALL_GUARD))
/* COMMAND.enable: every bridge on */
#define FW_ENABLE_ALL ((uint8_t)((1u << FW_NJ) - 1u))
/* PARAM CONTROLLER_JOINTS: every joint under test (the default: none held) */
#define FW_JOINTS_ALL ((uint32_t)((1u << FW_NJ) - 1u))

typedef enum {
    FW_EV_HELLO,
    FW_EV_CONFIG_OK,
    FW_EV_CONFIG_REJECTED,
    FW_EV_SAFE_ENTER,
    FW_EV_SAFE_EXIT
} fw_event_t;

typedef enum { FW_OK = 0, FW_ERR_LENGTH = -1, FW_ERR_UNKNOWN_ID = -2, FW_ERR_SEND = -3 } fw_status_t;

typedef struct {
    float zero_counts;    /* ADC count at 0 deg / 0 A */
    float per_count;      /* deg per count (pot) or A per count (current) */
} fw_calib_t;

/* CONFIG.controller (catalogue value table) */
typedef enum { FW_CTL_PID = 0, FW_CTL_SMC = 1, FW_CTL_ASMC = 2, FW_CTL_FSMC = 3 } fw_controller_t;

typedef struct {
    ctl_pid_gains_t pid;
    ctl_smc_params_t smc;
    ctl_asmc_params_t asmc;
    imp_params_t imp;
    ctl_fsmc_params_t fsmc;
    model_t model;
    int diff_mode;         /* 0 filtered finite difference, 1 super-twisting ([GV2019] eq. 44-48) */
    float sta_l;           /* rad/s^2, Lipschitz bound of the STA */
    float est_ko;          /* 1/s, momentum-observer gain */
    int est_source;        /* 0 measured current, 1 commanded torque */
    int est_kind;          /* f_hat from: 0 the momentum observer, 1 the Kalman filter (est_kf.h) */
    float est_q_tau;       /* (N.m)^2/s */
    float est_q_acc;       /* (rad/s)^2/s */
    float est_r;           /* rad^2 */
    fw_calib_t pot[FW_NJ];
    fw_calib_t cur[FW_NJ];
    motor_model_t motor;
    float tau_max;         /* N.m */
    float speed_filter_hz; /* derivative low-pass cut-off */
    float q_min_deg[FW_NJ];
    float q_max_deg[FW_NJ];
    float pot_rail_margin; /* counts from either rail that mean open/short */
    float current_max_a;   /* |I| above this is implausible */
    float overcurrent_a;   /* |I| above this for overcurrent_ms: sustained overcurrent */
    float overcurrent_ms;
    /* the joints under test (PARAM CONTROLLER_JOINTS): bit j set, joint j runs CONFIG.controller;
     * clear, it holds its reference with the PID (KPj/KIj/KDj). FW_JOINTS_ALL: none held */
    uint32_t ctl_joints;
    float interaction_limit; /* N.m: |f_hat| above it for interaction_ms forces the patient */
    float interaction_ms;
    /* torque drives (FW_DRIVE_TORQUE): D/A counts = dac_zero_counts + clamp(tau, +-tq_max_nm[j])
     * / tq_nm_per_volt[j] / dac_volts_per_count */
    float tq_nm_per_volt[FW_NJ]; /* N.m at the joint per volt of torque reference: the whole chain */
    float tq_max_nm[FW_NJ];      /* N.m: the chain's peak at the joint */
    float dac_zero_counts;       /* the D/A count of 0 V */
    float dac_volts_per_count;
    /* the F/T sensor (FW_FT_SENSOR): SR-6 on the handle's measured force */
    float ft_zero_counts;        /* the A/D count of 0 V (every channel) */
    float ft_n_per_count;        /* forces */
    float ft_nm_per_count;       /* torques */
    float interaction_limit_n;   /* N: |F| above it for interaction_ms forces the patient */
    /* the dead-man button (FW_DEADMAN) */
    float deadman_ms;            /* released this long -> SAFE (debounce) */
} fw_params_t;

typedef struct {
    const fw_io_t *io;
    void (*on_event)(void *ctx, fw_event_t ev, uint32_t tick, fw_faults_t faults);
    void *event_ctx;

    /* handshake and configuration */
    uint8_t pacing;          /* 0 lockstep, 1 real time (HELLO) */
    uint16_t tick_rate_hz;
    uint8_t controller;
    uint8_t period_ticks;
    uint16_t link_timeout_ms;
    uint8_t bad_frame_limit;
    uint8_t params_received;
    uint8_t params_invalid;
    uint16_t bad_param_id;   /* first refused PARAM id (CONFIG_ACK), 0xFFFF: none */
    uint8_t bad_waypoint;    /* first refused WAYPOINT index, 0xFF: none */
    fw_params_t p;
    traj_t traj;
    fw_state_t state;

    /* time: the rig's tick counter (its first tick after CONFIG is 0), unwrapped from the
     * 12-bit SENSOR/CLOCK field or set from CLOCK.tick_full (docs/protocol.md) */
    int have_tick;
    uint32_t tick;
    uint32_t t0;             /* the first tick seen after CONFIG: control and trajectory time start there */
    uint16_t tick_raw;       /* tick mod 4096, echoed in COMMAND and TELEM_REF */
    uint32_t last_sensor_tick;
    int have_rx_us;
    uint32_t last_rx_us;

    /* control */
    uint8_t telemetry_level;
    ctl_pid_state_t pid;
    ctl_asmc_state_t asmc;
    ctl_fsmc_state_t fsmc;
    imp_state_t imp;
    sta_t sta[FW_NJ];
    est_momentum_t est;
    est_kf_t kf[FW_NJ];
    est_kf_params_t kfp[FW_NJ];
    float w;
    float f_hat[FW_NJ];
    float k_a[FW_NJ];
    float k_b[FW_NJ];
    int have_prev;
    float prev_q[FW_NJ];
    float omega_f[FW_NJ];
    float alpha;             /* derivative filter coefficient */
    float duty[FW_NJ];
    uint16_t dac[FW_NJ];     /* torque joints: the D/A counts of the torque reference */
    uint8_t enable;          /* bit j: joint j's bridge enabled (torque joint: its servo-on) */
    float tau[FW_NJ];
    float s[FW_NJ];
    float q_d[FW_NJ];

    /* safety */
    fw_faults_t faults;
    uint8_t recover_count;
    uint8_t bad_consecutive;
    uint8_t implausible[2 * FW_NJ]; /* SR-1 debounce: the pots, then the current sensors */
    uint32_t overcurrent_ticks[FW_NJ]; /* SR-2: ticks since the first sample above the limit (0: none) */
    uint32_t overcurrent_quiet[FW_NJ]; /* SR-2: ticks since the last sample above the limit */
    uint32_t interaction_ticks[FW_NJ];
    uint32_t ft_over_ticks;  /* SR-6 with the F/T sensor: ticks since |F| first exceeded the limit */
    float ft[6];             /* the F/T sensor's last reading: N (fx fy fz), N.m (tx ty tz) */
    uint8_t deadman_released;   /* the dead-man button read released (0) since deadman_since */
    uint32_t deadman_since;

    /* counters */
    uint16_t bad_frames;
    uint32_t duplicates;
    uint32_t stale;
} fw_t;

void fw_init(fw_t *fw, const fw_io_t *io);
/* One decoded catalogue message. now_us: the port's monotonic clock. */
fw_status_t fw_on_message(fw_t *fw, uint16_t id, const uint8_t *payload, size_t len,
                          uint32_t now_us);
/* The port's framing layer found garbage, a bad CRC or a bad length. */
void fw_on_bad_frame(fw_t *fw);
/* Called by the port at least every millisecond: the wall-clock watchdog. */
void fw_poll(fw_t *fw, uint32_t now_us);

#endif /* FW_H */

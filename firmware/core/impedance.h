/*
 * Interaction-mode weighting and the desired trajectory under resistance.
 *
 * [GV2019] eq. 5-6:  h(f) = |f|^2 - R^2,  w(f) = 1 - 1 / (1 + b exp(-c h(f)))
 * with f the estimated interaction torque (N.m at the joints), the exp
 * argument clamped to +-60.
 *
 * [GV2019] eq. 7, interpretation of docs/controllers.md (joint space):
 *   hold:  dq_d = w (dq_r + k_r (q_r - q_d))
 *   yield: dq_d = w (dq_r + k_r (q_r - q_d)) + (1 - w) k_y (q - q_d)
 * integrated with explicit Euler at the control period;
 * ddq_d = w (ddq_r + k_r (dq_r - dq_d)) (+ (1 - w) k_y (dq - dq_d)),
 * the derivative with w held constant over the step.
 */
#ifndef IMPEDANCE_H
#define IMPEDANCE_H

#include "fw_config.h" /* FW_NJ */

typedef struct {
    float r;    /* N.m, radius of the robot-in-charge region */
    float b;
    float c;    /* 1/(N.m)^2 */
    float k_r;  /* 1/s, catch-up rate */
    float k_y;  /* 1/s, yield rate */
    int yield;  /* 0 hold, 1 yield */
    int enable; /* 0: w = 1 always (no impedance part) */
} imp_params_t;

typedef struct {
    float qd[FW_NJ];
    float dqd[FW_NJ];
    float ddqd[FW_NJ];
    int init;
} imp_state_t;

float imp_weight(const imp_params_t *p, const float f_hat[FW_NJ]);
void imp_reset(imp_state_t *st);
/* One step: r* the planned therapy trajectory, q/dq the measured state. */
void imp_shape(const imp_params_t *p, imp_state_t *st, float w, const float qr[FW_NJ],
               const float dqr[FW_NJ], const float ddqr[FW_NJ], const float q[FW_NJ], const float dq[FW_NJ],
               float dt);

#endif /* IMPEDANCE_H */

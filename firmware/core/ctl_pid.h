/*
 * PID comparison controller of [GV2019] eq. 49-50, signs as interpreted in
 * docs/controllers.md: with delta = q - q_d,
 *     tau = -(Kp delta + Kd delta_dot + Ki integral(delta) dt).
 */
#ifndef CTL_PID_H
#define CTL_PID_H

#include "fw_config.h" /* FW_NJ */

typedef struct {
    float kp[FW_NJ]; /* N.m/rad */
    float ki[FW_NJ]; /* N.m/(rad.s) */
    float kd[FW_NJ]; /* N.m.s/rad */
} ctl_pid_gains_t;

typedef struct {
    float integral[FW_NJ]; /* rad.s */
} ctl_pid_state_t;

void ctl_pid_reset(ctl_pid_state_t *st);
/*
 * One step of period dt (s). delta and ddelta per joint (rad, rad/s);
 * tau_max clamps the output (N.m); the integrator stops while the output
 * is clamped and the error would wind it further (conditional
 * integration). Writes tau (N.m).
 */
void ctl_pid_step(const ctl_pid_gains_t *g, ctl_pid_state_t *st, const float delta[FW_NJ],
                  const float ddelta[FW_NJ], float dt, float tau_max, float tau[FW_NJ]);

#endif /* CTL_PID_H */

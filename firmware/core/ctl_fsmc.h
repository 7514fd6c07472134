/*
 * Fuzzy sliding-mode controller with a PID surface, [FSMC-exo] eq. 6-20:
 *   e = q_d - q
 *   s = Kp e + Ki int(e) + Kd de                                      (6)
 *   u_eq  = M (Kd^-1 Kp de + Kd^-1 Ki e + ddq_d) + F(dq) - g(q)        (11)
 *   u_hit = eps M Kd^-1 sat(s / delta),  eps = eps_hat + d_eps        (12, 13, 17)
 *   d_eps = d_eps_max * FC(s / s_scale, ds / ds_scale)
 *   tau   = u_eq + u_hit                                               (9)
 * The paper's arm is gravity balanced; this plant is not, so u_eq also
 * cancels the modelled gravity g(q) (model.h), and V (Coriolis) is taken
 * as 0 with the diagonal inertia.
 */
#ifndef CTL_FSMC_H
#define CTL_FSMC_H

#include "ctl.h"
#include "model.h"

typedef struct {
    float kp[FW_NJ];
    float ki[FW_NJ];
    float kd[FW_NJ];
    float eps_hat[FW_NJ];  /* rad/s^2 ... in the units of ds */
    float deps_max[FW_NJ];
    float delta[FW_NJ];    /* boundary layer of sat(s / delta) */
    float s_scale[FW_NJ];
    float ds_scale[FW_NJ];
} ctl_fsmc_params_t;

typedef struct {
    float integral[FW_NJ];
    float s_prev[FW_NJ];
    int init;
} ctl_fsmc_state_t;

void ctl_fsmc_reset(ctl_fsmc_state_t *st);
void ctl_fsmc_step(const ctl_fsmc_params_t *p, const model_t *md, ctl_fsmc_state_t *st,
                   const ctl_in_t *in, ctl_out_t *out);

#endif /* CTL_FSMC_H */

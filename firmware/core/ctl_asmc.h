/*
 * Impedance adaptive sliding-mode controller, [GV2019] eq. 19-24, as written
 * out in docs/controllers.md:
 *
 *   S      = delta + H delta_b                                     (20)
 *   nu     = 1 + lambda sqrt(eps + |q_v|^2),  q_v = [q; dq]
 *   tau_tr = -K_tr nu S/(|S| + eps_s) - Pi_tr,  Pi_tr = delta_b - H ddq_d     (22)
 *   tau_c  = -K_c  nu S/(|S| + eps_s) - Pi_c,   Pi_c  = delta_b + H M^-1 f_hat (22)
 *            (yield: Pi_c = delta_b)
 *   tau    = M H^-1 (w tau_tr + (1 - w) tau_c)                       (19, interpretation)
 *   dK_ii  = (g0 + g1 |q_v|) K_ii (rho_i - alpha) - Ma_ii [K_ii - K+]_+ + Ma_ii [mu - K_ii]_+   (23)
 *
 * rho_i is |S_i| / (|S| + eps_s) low-passed with time constant ratio_tau
 * (the paper's filtered component ratio). K_tr and K_c adapt by the same
 * law, explicit Euler at the control period. Gains K are in rad/s (they
 * multiply S/|S| in the sliding dynamics dS/dt = -K nu S/|S| + ...).
 */
#ifndef CTL_ASMC_H
#define CTL_ASMC_H

#include "ctl.h"
#include "model.h"

typedef struct {
    float h[FW_NJ];       /* s */
    float ktr0[FW_NJ];    /* rad/s */
    float kc0[FW_NJ];     /* rad/s */
    float k_plus;     /* upper bound K+ */
    float mu;         /* lower bound mu (eq. 24) */
    float adapt_m[FW_NJ]; /* adaptation matrix M_ii */
    float gamma0;
    float gamma1;
    float alpha;
    float lambda;
    float eps;
    float eps_s;      /* rad, regularisation of S/|S| */
    float ratio_tau;  /* s */
    int yield;        /* 0 hold: Pi_c with the f_hat term; 1 yield: without */
} ctl_asmc_params_t;

typedef struct {
    float ktr[FW_NJ];
    float kc[FW_NJ];
    float rho[FW_NJ];
    int init;
} ctl_asmc_state_t;

void ctl_asmc_reset(ctl_asmc_state_t *st);
void ctl_asmc_step(const ctl_asmc_params_t *p, const model_t *md, ctl_asmc_state_t *st,
                   const ctl_in_t *in, ctl_out_t *out);

#endif /* CTL_ASMC_H */

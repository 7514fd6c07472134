/*
 * First-order sliding-mode comparison controller, [GV2019] eq. 51-52 with
 * the signs of docs/controllers.md:  tau = -K sign(delta + H delta_dot),
 * sign(0) = 0.
 */
#ifndef CTL_SMC_H
#define CTL_SMC_H

#include "ctl.h"

typedef struct {
    float k[FW_NJ]; /* N.m */
    float h[FW_NJ]; /* s */
} ctl_smc_params_t;

void ctl_smc_step(const ctl_smc_params_t *p, const ctl_in_t *in, ctl_out_t *out);

#endif /* CTL_SMC_H */

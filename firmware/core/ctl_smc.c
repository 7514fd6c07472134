#include "ctl_smc.h"

void ctl_smc_step(const ctl_smc_params_t *p, const ctl_in_t *in, ctl_out_t *out)
{
    int j;
    for (j = 0; j < FW_NJ; ++j) {
        /* [GV2019] eq. 52: S = delta + H delta_dot */
        const float s = (in->q[j] - in->qd[j]) + p->h[j] * in->ddelta[j];
        /* [GV2019] eq. 51: tau = -K sign(S) */
        out->s[j] = s;
        out->tau[j] = s > 0.0f ? -p->k[j] : (s < 0.0f ? p->k[j] : 0.0f);
        out->k_a[j] = p->k[j];
        out->k_b[j] = 0.0f;
    }
}

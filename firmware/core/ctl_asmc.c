#include "ctl_asmc.h"

#include <math.h>

void ctl_asmc_reset(ctl_asmc_state_t *st) { st->init = 0; }

static float adapt(float k, float rate, float rho, float alpha, float am, float k_plus, float mu)
{
    /* [GV2019] eq. 23: dK = (g0 + g1|q_v|) K (rho - alpha) - M [K - K+]_+ + M [mu - K]_+ */
    const float over = k - k_plus > 0.0f ? k - k_plus : 0.0f;
    const float under = mu - k > 0.0f ? mu - k : 0.0f;
    return rate * k * (rho - alpha) - am * over + am * under;
}

void ctl_asmc_step(const ctl_asmc_params_t *p, const model_t *md, ctl_asmc_state_t *st,
                   const ctl_in_t *in, ctl_out_t *out)
{
    float s[FW_NJ], s2 = 0.0f, norm_s, qv2 = 0.0f, nu, qv;
    int j;
    if (!st->init) {
        for (j = 0; j < FW_NJ; ++j) {
            st->ktr[j] = p->ktr0[j];
            st->kc[j] = p->kc0[j];
            st->rho[j] = 0.5f;
        }
        st->init = 1;
    }
    for (j = 0; j < FW_NJ; ++j) {
        /* [GV2019] eq. 20: S = delta_a + H delta_b */
        s[j] = (in->q[j] - in->qd[j]) + p->h[j] * in->ddelta[j];
    }
    /* |S| and |q_v|^2 = |q|^2 + |dq|^2, summed in joint order */
    for (j = 0; j < FW_NJ; ++j) {
        s2 += s[j] * s[j];
    }
    norm_s = sqrtf(s2);
    for (j = 0; j < FW_NJ; ++j) {
        qv2 += in->q[j] * in->q[j];
    }
    for (j = 0; j < FW_NJ; ++j) {
        qv2 += in->dq[j] * in->dq[j];
    }
    qv = sqrtf(qv2);
    nu = 1.0f + p->lambda * sqrtf(p->eps + qv2);
    for (j = 0; j < FW_NJ; ++j) {
        const float unit = s[j] / (norm_s + p->eps_s);
        /* [GV2019] eq. 22 */
        const float pi_tr = in->ddelta[j] - p->h[j] * in->ddqd[j];
        float pi_c = in->ddelta[j];
        float tau_tr, tau_c, v;
        if (!p->yield) {
            pi_c += p->h[j] * in->f_hat[j] / md->m[j];
        }
        tau_tr = -st->ktr[j] * nu * unit - pi_tr;
        tau_c = -st->kc[j] * nu * unit - pi_c;
        /* [GV2019] eq. 19 (interpretation): tau = M H^-1 (w tau_tr + (1 - w) tau_c) */
        v = in->w * tau_tr + (1.0f - in->w) * tau_c;
        out->tau[j] = md->m[j] * v / p->h[j];
        out->s[j] = s[j];
        out->k_a[j] = st->ktr[j];
        out->k_b[j] = st->kc[j];
    }
    /* adapt the gains for the next step (eq. 23), explicit Euler */
    {
        const float rate = p->gamma0 + p->gamma1 * qv;
        const float a = p->ratio_tau > 0.0f ? in->dt / (p->ratio_tau + in->dt) : 1.0f;
        for (j = 0; j < FW_NJ; ++j) {
            const float ratio = fabsf(s[j]) / (norm_s + p->eps_s);
            st->rho[j] += a * (ratio - st->rho[j]);
            st->ktr[j] += in->dt * adapt(st->ktr[j], rate, st->rho[j], p->alpha, p->adapt_m[j],
                                         p->k_plus, p->mu);
            st->kc[j] += in->dt * adapt(st->kc[j], rate, st->rho[j], p->alpha, p->adapt_m[j],
                                        p->k_plus, p->mu);
        }
    }
}

#include "ctl_fsmc.h"

#include "fuzzy.h"

void ctl_fsmc_reset(ctl_fsmc_state_t *st) { st->init = 0; }

void ctl_fsmc_step(const ctl_fsmc_params_t *p, const model_t *md, ctl_fsmc_state_t *st,
                   const ctl_in_t *in, ctl_out_t *out)
{
    float g[FW_NJ];
    int j;
    model_gravity(md, in->q, g);
    for (j = 0; j < FW_NJ; ++j) {
        const float e = in->qd[j] - in->q[j];
        const float de = -in->ddelta[j]; /* e = -(q - q_d) */
        float s, ds, sat, eps, deps, u_eq, u_hit;
        st->integral[j] += e * in->dt;
        /* [FSMC-exo] eq. 6 */
        s = p->kp[j] * e + p->ki[j] * st->integral[j] + p->kd[j] * de;
        ds = st->init ? (s - st->s_prev[j]) / in->dt : 0.0f;
        st->s_prev[j] = s;
        /* [FSMC-exo] eq. 17: eps = eps_hat + FC(s, ds) */
        deps = p->deps_max[j] * fuzzy_deps(s / p->s_scale[j], ds / p->ds_scale[j]);
        eps = p->eps_hat[j] + deps;
        /* [FSMC-exo] eq. 11 (+ gravity, see the header) */
        u_eq = md->m[j] * (p->kp[j] / p->kd[j] * de + p->ki[j] / p->kd[j] * e + in->ddqd[j])
               + model_friction(md, j, in->dq[j]) - g[j];
        /* [FSMC-exo] eq. 12-13: sat(s / delta) */
        sat = s / p->delta[j];
        if (sat > 1.0f) {
            sat = 1.0f;
        } else if (sat < -1.0f) {
            sat = -1.0f;
        }
        u_hit = eps * md->m[j] / p->kd[j] * sat;
        out->tau[j] = u_eq + u_hit;
        out->s[j] = s;
        out->k_a[j] = eps;
        out->k_b[j] = deps;
    }
    st->init = 1;
}

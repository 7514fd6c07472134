#include "est_momentum.h"

void est_momentum_reset(est_momentum_t *e) { e->init = 0; }

void est_momentum_step(est_momentum_t *e, const model_t *md, float k_o, const float q[FW_NJ],
                       const float dq[FW_NJ], const float tau_m[FW_NJ], float dt)
{
    float g[FW_NJ];
    int j;
    if (!e->init) {
        for (j = 0; j < FW_NJ; ++j) {
            e->integral[j] = 0.0f;
            e->p0[j] = md->m[j] * dq[j];
            e->r[j] = 0.0f;
        }
        e->init = 1;
        return;
    }
    model_gravity(md, q, g);
    for (j = 0; j < FW_NJ; ++j) {
        e->integral[j] += (tau_m[j] + g[j] + e->r[j]) * dt;
        e->r[j] = k_o * (md->m[j] * dq[j] - e->p0[j] - e->integral[j]);
    }
}

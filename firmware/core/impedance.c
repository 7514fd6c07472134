#include "impedance.h"

#include <math.h>

float imp_weight(const imp_params_t *p, const float f_hat[FW_NJ])
{
    float x, f2 = 0.0f;
    int j;
    if (!p->enable) {
        return 1.0f;
    }
    for (j = 0; j < FW_NJ; ++j) {
        f2 += f_hat[j] * f_hat[j];
    }
    /* [GV2019] eq. 5: h = |f|^2 - R^2 */
    x = -p->c * (f2 - p->r * p->r);
    if (x > 60.0f) {
        x = 60.0f;
    } else if (x < -60.0f) {
        x = -60.0f;
    }
    /* [GV2019] eq. 6: w = 1 - 1 / (1 + b exp(-c h)) */
    return 1.0f - 1.0f / (1.0f + p->b * expf(x));
}

void imp_reset(imp_state_t *st) { st->init = 0; }

void imp_shape(const imp_params_t *p, imp_state_t *st, float w, const float qr[FW_NJ],
               const float dqr[FW_NJ], const float ddqr[FW_NJ], const float q[FW_NJ], const float dq[FW_NJ],
               float dt)
{
    int j;
    if (!st->init) {
        for (j = 0; j < FW_NJ; ++j) {
            st->qd[j] = qr[j];
            st->dqd[j] = dqr[j];
            st->ddqd[j] = ddqr[j];
        }
        st->init = 1;
        return;
    }
    for (j = 0; j < FW_NJ; ++j) {
        /* [GV2019] eq. 7 (interpretation): dq_d = w (dq_r + k_r (q_r - q_d)) [+ (1 - w) k_y (q - q_d)] */
        float v = w * (dqr[j] + p->k_r * (qr[j] - st->qd[j]));
        float a = w * (ddqr[j] + p->k_r * (dqr[j] - st->dqd[j]));
        if (p->yield) {
            v += (1.0f - w) * p->k_y * (q[j] - st->qd[j]);
            a += (1.0f - w) * p->k_y * (dq[j] - st->dqd[j]);
        }
        st->qd[j] += v * dt;
        st->dqd[j] = v;
        st->ddqd[j] = a;
    }
}

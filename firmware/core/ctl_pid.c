#include "ctl_pid.h"

void ctl_pid_reset(ctl_pid_state_t *st)
{
    int j;
    for (j = 0; j < FW_NJ; ++j) {
        st->integral[j] = 0.0f;
    }
}

void ctl_pid_step(const ctl_pid_gains_t *g, ctl_pid_state_t *st, const float delta[FW_NJ],
                  const float ddelta[FW_NJ], float dt, float tau_max, float tau[FW_NJ])
{
    int j;
    for (j = 0; j < FW_NJ; ++j) {
        const float integral = st->integral[j] + delta[j] * dt;
        /* [GV2019] eq. 49-50: tau = -(Kp d + Kd d' + Ki int d) */
        float u = -(g->kp[j] * delta[j] + g->kd[j] * ddelta[j] + g->ki[j] * integral);
        if (u > tau_max) {
            u = tau_max;
            if (delta[j] > 0.0f) { /* pushing further negative is impossible */
                st->integral[j] = integral;
            }
        } else if (u < -tau_max) {
            u = -tau_max;
            if (delta[j] < 0.0f) {
                st->integral[j] = integral;
            }
        } else {
            st->integral[j] = integral;
        }
        tau[j] = u;
    }
}

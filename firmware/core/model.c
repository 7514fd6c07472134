#include "model.h"

#include <math.h>

/* The orthosis's gimbal (model.h): its first joint tilts the head, its second turns it. Joints
 * after the second have no gravity term in this nominal model; a one-joint device is the first
 * joint with the second held at 0. (The index expressions keep every constant index in bounds.) */
#define MODEL_J2 (FW_NJ > 1 ? 1 : 0)

void model_gravity(const model_t *md, const float q[FW_NJ], float g[FW_NJ])
{
    const float q_second = FW_NJ > 1 ? q[MODEL_J2] : 0.0f;
    int j;
    for (j = 0; j < FW_NJ; ++j) {
        g[j] = 0.0f;
    }
    g[0] = sinf(q[0]) * (md->g1a + md->g1b * cosf(q_second));
    if (FW_NJ > 1) {
        g[MODEL_J2] = md->g1b * cosf(q[0]) * sinf(q_second);
    }
}

float model_friction(const model_t *md, int j, float dq)
{
    /* sign(dq) regularised as dq / (|dq| + v_s): a noisy speed estimate near
     * rest must not flip the full Coulomb torque every step */
    const float sgn = dq / (fabsf(dq) + MODEL_FRICTION_VS);
    return md->fric_b[j] * dq + md->fric_c[j] * sgn;
}

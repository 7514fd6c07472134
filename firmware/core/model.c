#include "model.h"

#include <math.h>

void model_gravity(const model_t *md, const float q[2], float g[2])
{
    g[0] = sinf(q[0]) * (md->g1a + md->g1b * cosf(q[1]));
    g[1] = md->g1b * cosf(q[0]) * sinf(q[1]);
}

float model_friction(const model_t *md, int j, float dq)
{
    /* sign(dq) regularised as dq / (|dq| + v_s): a noisy speed estimate near
     * rest must not flip the full Coulomb torque every step */
    const float sgn = dq / (fabsf(dq) + MODEL_FRICTION_VS);
    return md->fric_b[j] * dq + md->fric_c[j] * sgn;
}

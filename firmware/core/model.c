#include "model.h"

#include <math.h>

void model_gravity(const model_t *md, const float q[2], float g[2])
{
    g[0] = sinf(q[0]) * (md->g1a + md->g1b * cosf(q[1]));
    g[1] = md->g1b * cosf(q[0]) * sinf(q[1]);
}

float model_friction(const model_t *md, int j, float dq)
{
    const float sgn = dq > 0.0f ? 1.0f : (dq < 0.0f ? -1.0f : 0.0f);
    return md->fric_b[j] * dq + md->fric_c[j] * sgn;
}

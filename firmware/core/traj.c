#include "traj.h"

#include <math.h>

static float sigmoid(float x) { return 1.0f / (1.0f + expf(-x)); }

void traj_init(traj_t *tr)
{
    tr->n = 0u;
    tr->steepness = 10.0f;
    tr->shape = 0;
}

int traj_set_waypoint(traj_t *tr, uint8_t index, float t, const float q[FW_NJ])
{
    int j;
    if (index >= FW_MAX_WAYPOINTS) {
        return -1;
    }
    tr->wp[index].t = t;
    for (j = 0; j < FW_NJ; ++j) {
        tr->wp[index].q[j] = q[j];
    }
    return 0;
}

int traj_validate(const traj_t *tr, uint8_t n)
{
    uint8_t k;
    if (n > FW_MAX_WAYPOINTS) {
        return -1;
    }
    for (k = 1u; k < n; ++k) {
        if (!(tr->wp[k].t > tr->wp[k - 1u].t)) {
            return -1;
        }
    }
    return 0;
}

void traj_eval(const traj_t *tr, float t, traj_sample_t *out)
{
    uint8_t k = 0u;
    int j;
    if (tr->n == 0u) {
        for (j = 0; j < FW_NJ; ++j) {
            out->q[j] = 0.0f;
            out->dq[j] = 0.0f;
            out->ddq[j] = 0.0f;
        }
        return;
    }
    if (t <= tr->wp[0].t || tr->n == 1u) {
        k = (t <= tr->wp[0].t) ? 0u : (uint8_t)(tr->n - 1u);
        for (j = 0; j < FW_NJ; ++j) {
            out->q[j] = tr->wp[k].q[j];
            out->dq[j] = 0.0f;
            out->ddq[j] = 0.0f;
        }
        return;
    }
    while (k + 1u < tr->n && t >= tr->wp[k + 1u].t) {
        ++k;
    }
    if (k + 1u >= tr->n) {
        for (j = 0; j < FW_NJ; ++j) {
            out->q[j] = tr->wp[tr->n - 1u].q[j];
            out->dq[j] = 0.0f;
            out->ddq[j] = 0.0f;
        }
        return;
    }
    if (tr->shape == 1) {
        const float T = tr->wp[k + 1u].t - tr->wp[k].t;
        const float u = (t - tr->wp[k].t) / T;
        const float pi = 3.14159265358979f;
        const float c = cosf(pi * u), sn = sinf(pi * u);
        for (j = 0; j < FW_NJ; ++j) {
            const float dz = tr->wp[k + 1u].q[j] - tr->wp[k].q[j];
            out->q[j] = tr->wp[k].q[j] + dz * 0.5f * (1.0f - c);
            out->dq[j] = dz * 0.5f * pi * sn / T;
            out->ddq[j] = dz * 0.5f * pi * pi * c / (T * T);
        }
        return;
    }
    {
        /* docs/controllers.md, closed form of [GV2019] eq. 14-18:
         * s(t) = z0 + (zf - z0) (sig(a(u - 1/2)) - sig(-a/2)) / (sig(a/2) - sig(-a/2)) */
        const float a = tr->steepness;
        const float T = tr->wp[k + 1u].t - tr->wp[k].t;
        const float u = (t - tr->wp[k].t) / T;
        const float lo = sigmoid(-0.5f * a);
        const float span = sigmoid(0.5f * a) - lo;
        const float s = sigmoid(a * (u - 0.5f));
        const float ds = s * (1.0f - s);              /* sig' */
        const float dds = ds * (1.0f - 2.0f * s);     /* sig'' */
        for (j = 0; j < FW_NJ; ++j) {
            const float dz = tr->wp[k + 1u].q[j] - tr->wp[k].q[j];
            out->q[j] = tr->wp[k].q[j] + dz * (s - lo) / span;
            out->dq[j] = dz * ds * a / (span * T);
            out->ddq[j] = dz * dds * a * a / (span * T * T);
        }
    }
}

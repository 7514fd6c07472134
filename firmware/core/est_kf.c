#include "est_kf.h"

void est_kf_params(est_kf_params_t *kp, float m, float dt, float r, float q_tau, float q_acc)
{
    const float dt2 = dt * dt, dt3 = dt2 * dt, dt4 = dt3 * dt, dt5 = dt4 * dt;
    kp->a = dt;
    kp->c = dt2 / (2.0f * m);
    kp->d = dt / m;
    kp->b0 = dt2 / (2.0f * m);
    kp->b1 = dt / m;
    kp->q[0] = q_tau * dt5 / (20.0f * m * m) + q_acc * dt3 / 3.0f;
    kp->q[1] = q_tau * dt4 / (8.0f * m * m) + q_acc * dt2 / 2.0f;
    kp->q[2] = q_tau * dt3 / (6.0f * m);
    kp->q[3] = q_tau * dt3 / (3.0f * m * m) + q_acc * dt;
    kp->q[4] = q_tau * dt2 / (2.0f * m);
    kp->q[5] = q_tau * dt;
    kp->r = r;
}

void est_kf_reset(est_kf_t *kf) { kf->init = 0; }

void est_kf_step(est_kf_t *kf, const est_kf_params_t *kp, float z)
{
    float *x = kf->x, *p = kf->p;
    if (!kf->init) {
        x[0] = z;
        x[1] = 0.0f;
        x[2] = 0.0f;
        p[0] = 1e-4f;
        p[1] = 0.0f;
        p[2] = 0.0f;
        p[3] = 1e-2f;
        p[4] = 0.0f;
        p[5] = 1e-2f;
        kf->u = 0.0f;
        kf->init = 1;
    } else {
        const float a = kp->a, c = kp->c, d = kp->d;
        /* x = F x + B u */
        const float r00 = p[0] + a * p[1] + c * p[2];
        const float r01 = p[1] + a * p[3] + c * p[4];
        const float r02 = p[2] + a * p[4] + c * p[5];
        const float r11 = p[3] + d * p[4];
        const float r12 = p[4] + d * p[5];
        x[0] = x[0] + a * x[1] + c * x[2] + kp->b0 * kf->u;
        x[1] = x[1] + d * x[2] + kp->b1 * kf->u;
        /* P = F P F' + Q */
        p[0] = r00 + a * r01 + c * r02 + kp->q[0];
        p[1] = r01 + d * r02 + kp->q[1];
        p[2] = r02 + kp->q[2];
        p[3] = r11 + d * r12 + kp->q[3];
        p[4] = r12 + kp->q[4];
        p[5] = p[5] + kp->q[5];
    }
    {
        /* y = z - H x, S = H P H' + R, K = P H' / S, P = (I - K H) P */
        const float p00 = p[0], p01 = p[1], p02 = p[2];
        const float y = z - x[0];
        const float s = p00 + kp->r;
        const float k0 = p00 / s, k1 = p01 / s, k2 = p02 / s;
        x[0] += k0 * y;
        x[1] += k1 * y;
        x[2] += k2 * y;
        p[0] = p00 - k0 * p00;
        p[1] = p01 - k0 * p01;
        p[2] = p02 - k0 * p02;
        p[3] -= k1 * p01;
        p[4] -= k1 * p02;
        p[5] -= k2 * p02;
        kf->nis = y * y / s;
    }
}

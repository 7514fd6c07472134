/*
 * Generalized-momentum observer (De Luca; Haddadin) per joint, with the
 * diagonal nominal inertia of model.h:
 *   r = K_O (M dq - p0 - int(tau_m + g(q) + r) dt),   dr/dt = K_O (tau_ext - r)
 * tau_m is the motor torque at the joint, from the measured current
 * (Kt_out I) or from the command. r is the firmware's f_hat, the
 * interaction torque the impedance weighting ([GV2019] eq. 5-6) reacts to;
 * unmodelled friction shows up in it and the weighting's radius R must
 * sit above it.
 */
#ifndef EST_MOMENTUM_H
#define EST_MOMENTUM_H

#include "model.h"

typedef struct {
    float integral[FW_NJ];
    float p0[FW_NJ];
    float r[FW_NJ];
    int init;
} est_momentum_t;

void est_momentum_reset(est_momentum_t *e);
void est_momentum_step(est_momentum_t *e, const model_t *md, float k_o, const float q[FW_NJ],
                       const float dq[FW_NJ], const float tau_m[FW_NJ], float dt);

#endif /* EST_MOMENTUM_H */

/*
 * The firmware's nominal model of its device: diagonal inertia, gravity
 * of the gimbal and head, joint friction. Used by the model-based
 * controllers ([GV2019] eq. 19, [FSMC-exo] eq. 11) and the momentum observer.
 *
 *   M(q)  ~ diag(m[0], .., m[FW_NJ-1])                     (kg.m^2, constant)
 *   g1(q) = sin(q1) (g1a + g1b cos(q2))            gravity torque on q1 (N.m)
 *   g2(q) = g1b cos(q1) sin(q2)                    gravity torque on q2
 *   F(dq) = b dq + tau_c dq / (|dq| + v_s)         friction ([FSMC-exo] eq. 3), sign regularised
 *
 * Gravity torques are what gravity applies (they push a tilted head further).
 * The gravity terms are the orthosis's gimbal, joints 1 and 2; any further joint has none
 * (model.c).
 */
#ifndef MODEL_H
#define MODEL_H

#include "fw_config.h" /* FW_NJ */

#define MODEL_FRICTION_VS 0.05f /* rad/s */

typedef struct {
    float m[FW_NJ];
    float g1a;
    float g1b;
    float fric_b[FW_NJ];
    float fric_c[FW_NJ];
} model_t;

void model_gravity(const model_t *md, const float q[FW_NJ], float g[FW_NJ]);
float model_friction(const model_t *md, int j, float dq);

#endif /* MODEL_H */

/*
 * What every controller sees and gives back, per control step (FW_NJ joints).
 * Conventions (docs/controllers.md): q in rad, delta = q - q_d ([GV2019]);
 * [FSMC-exo]'s controller uses e = q_d - q internally.
 */
#ifndef CTL_H
#define CTL_H

#include "fw_config.h" /* FW_NJ */

typedef struct {
    float q[FW_NJ];      /* rad, measured */
    float dq[FW_NJ];     /* rad/s, estimated */
    float qd[FW_NJ];     /* rad, desired */
    float dqd[FW_NJ];    /* rad/s */
    float ddqd[FW_NJ];   /* rad/s^2 */
    float ddelta[FW_NJ]; /* rad/s, delta_b = d(q - q_d)/dt as estimated (FD or STA) */
    float f_hat[FW_NJ];  /* N.m, estimated interaction torque at the joints */
    float w;         /* [GV2019] eq. 6 weighting, 1 = robot in charge */
    float dt;        /* s, control period */
} ctl_in_t;

typedef struct {
    float tau[FW_NJ]; /* N.m */
    float s[FW_NJ];   /* error or sliding variable */
    float k_a[FW_NJ]; /* ASMC: K_tr; FSMC: epsilon */
    float k_b[FW_NJ]; /* ASMC: K_c;  FSMC: delta epsilon */
} ctl_out_t;

#endif /* CTL_H */

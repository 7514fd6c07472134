/*
 * Therapy trajectory between waypoints (t_k, zeta_0) and (t_k+1, zeta_f):
 * shape 0, the sigmoid of [GV2019] eq. 14-18 in the closed form of
 * docs/controllers.md (a logistic segment normalised to hit both ends);
 * shape 1, a half cosine zeta_0 + (zeta_f - zeta_0)(1 - cos(pi u))/2, which
 * between a sinusoid's extrema is that sinusoid exactly ([FSMC-exo] eq. 21).
 */
#ifndef TRAJ_H
#define TRAJ_H

#include <stdint.h>

#include "fw_config.h"

typedef struct {
    float t;     /* s from the start of the therapy */
    float q[FW_NJ];  /* rad */
} traj_waypoint_t;

typedef struct {
    traj_waypoint_t wp[FW_MAX_WAYPOINTS];
    uint8_t n;
    float steepness; /* a, dimensionless, default 10 */
    int shape;       /* 0 sigmoid ([GV2019] eq. 14-18), 1 half cosine (exact sinusoid between extrema) */
} traj_t;

typedef struct {
    float q[FW_NJ];   /* rad */
    float dq[FW_NJ];  /* rad/s */
    float ddq[FW_NJ]; /* rad/s^2 */
} traj_sample_t;

void traj_init(traj_t *tr);
/* Returns 0, or -1 if index is out of range. */
int traj_set_waypoint(traj_t *tr, uint8_t index, float t, const float q[FW_NJ]);
/* Waypoint times must be strictly increasing: returns 0 or -1. */
int traj_validate(const traj_t *tr, uint8_t n);
void traj_eval(const traj_t *tr, float t, traj_sample_t *out);

#endif /* TRAJ_H */

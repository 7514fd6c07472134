/*
 * The interaction-torque Kalman filter of rig/estimator.py, in float, per
 * joint: x = [theta, omega, tau_ext], tau_ext a random walk, input
 * u = tau_m + g(q) - F(omega_hat), measurement theta (see the Python module
 * for F, B, Q). P is symmetric and kept as its six distinct entries
 * (p00 p01 p02 p11 p12 p22); predict and update are unrolled for the fixed
 * structure of F. Float, not double: the Cortex-M4F has a single-precision
 * FPU; the back-to-back test (tests/test_back_to_back.py) bounds the
 * difference to the float64 reference.
 */
#ifndef EST_KF_H
#define EST_KF_H

typedef struct {
    float a, c, d;  /* F = [[1, a, c], [0, 1, d], [0, 0, 1]] */
    float b0, b1;   /* B = [b0, b1, 0] */
    float q[6];     /* Q, distinct entries */
    float r;        /* measurement variance (rad^2) */
} est_kf_params_t;

typedef struct {
    float x[3];
    float p[6];
    float u;    /* the input for the next prediction */
    float nis;
    int init;
} est_kf_t;

void est_kf_params(est_kf_params_t *kp, float m, float dt, float r, float q_tau, float q_acc);
void est_kf_reset(est_kf_t *kf);
/* Predict with the stored input (from the second call on), then update with z. */
void est_kf_step(est_kf_t *kf, const est_kf_params_t *kp, float z);

#endif /* EST_KF_H */

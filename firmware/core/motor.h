/*
 * The firmware's own actuator model: joint torque command -> PWM duty.
 * Steady-state DC motor at the output shaft:
 *     V = R tau / Kt_out + Ke_out omega   (back-EMF term optional)
 *     duty = V / V_supply, clamped to +-duty_max.
 */
#ifndef MOTOR_H
#define MOTOR_H

typedef struct {
    float r_ohm;       /* winding resistance */
    float kt_out;      /* N.m/A at the output shaft (ratio and efficiency included) */
    float ke_out;      /* V.s/rad at the output shaft */
    float supply_v;    /* H-bridge supply */
    float duty_max;    /* |duty| limit, 0..1 */
    int backemf_comp;  /* add Ke omega to the voltage */
} motor_model_t;

float motor_duty(const motor_model_t *m, float tau, float omega);

#endif /* MOTOR_H */

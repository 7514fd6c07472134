#include "motor.h"

float motor_duty(const motor_model_t *m, float tau, float omega)
{
    float v = m->r_ohm * tau / m->kt_out;
    float d;
    if (m->backemf_comp) {
        v += m->ke_out * omega;
    }
    d = v / m->supply_v;
    if (d > m->duty_max) {
        d = m->duty_max;
    } else if (d < -m->duty_max) {
        d = -m->duty_max;
    }
    return d;
}

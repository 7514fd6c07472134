/*
 * A value beyond its signal's wire range goes out as the range's end, NaN as 0: the
 * generated encoders convert float to integer, which is undefined behaviour out of range
 * (found by firmware/fuzz/fuzz_fw.c). The range is the field's, read back through the
 * generated decoder. Used by fw.c and the generated gen/fw_glue.c.
 */
#ifndef FW_WIRE_H
#define FW_WIRE_H

#include <stdint.h>

static inline float fw_wire(float v, float lo, float hi)
{
    if (v != v) {
        return 0.0f;
    }
    return v < lo ? lo : (v > hi ? hi : v);
}

#define FW_ENC_S16(sig, v)                                                                         \
    proto_msgs_##sig##_encode(                                                                     \
        fw_wire((v), proto_msgs_##sig##_decode(INT16_MIN), proto_msgs_##sig##_decode(INT16_MAX)))
#define FW_ENC_U16(sig, v) proto_msgs_##sig##_encode(fw_wire((v), 0.0f, proto_msgs_##sig##_decode(UINT16_MAX)))

#endif /* FW_WIRE_H */

/*
 * libFuzzer harness: the firmware's whole input path, as the host port runs
 * it (port/host/main.c): bytes -> frame_decoder_feed -> fw_on_message /
 * fw_on_bad_frame -> the control step -> what the firmware sends, plus
 * fw_poll as the clock advances.
 *
 * A CRC almost never comes out of random bytes, so besides raw bytes the
 * input drives a small script whose records become valid frames: any id
 * (the firmware's own six most often) with the catalogue length or any
 * other, SENSOR frames for the next tick, PARAM values of any bit pattern,
 * and clock jumps. The first byte may ask for a HELLO + CONFIG(start)
 * preamble so that most inputs reach RUN and the control step at once.
 *
 * Everything the firmware sends is checked against docs/protocol.md's
 * rules on the fields (the ones rig/protocol_monitor.py applies to a run):
 * the catalogue length, |duty| <= 1, a defined state, defined fault bits,
 * no bridge enabled outside RUN. A breach aborts, like ASan and UBSan.
 *
 *   make -C firmware fuzz && make -C firmware fuzz-run
 */
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "../core/frame.h"
#include "../core/fw.h"
#include "../core/gen/fw_fuzz.h"
#include "../core/gen/proto_msgs.h"

static fw_t fw;
static frame_decoder_t dec;
static uint32_t now_us;

static void fail(const char *what, uint16_t id)
{
    fprintf(stderr, "fuzz_fw: %s (id 0x%02x, state %d, faults 0x%04x)\n", what, (unsigned)id,
            (int)fw.state, (unsigned)fw.faults);
    abort();
}

static size_t catalogue_length(uint16_t id)
{
    switch (id) {
    case PROTO_MSGS_IDENT_FRAME_ID: return PROTO_MSGS_IDENT_LENGTH;
    case PROTO_MSGS_CONFIG_ACK_FRAME_ID: return PROTO_MSGS_CONFIG_ACK_LENGTH;
    case PROTO_MSGS_COMMAND_FRAME_ID: return PROTO_MSGS_COMMAND_LENGTH;
    case PROTO_MSGS_TELEM_REF_FRAME_ID: return PROTO_MSGS_TELEM_REF_LENGTH;
    case PROTO_MSGS_TELEM_CTRL_FRAME_ID: return PROTO_MSGS_TELEM_CTRL_LENGTH;
    case PROTO_MSGS_TELEM_GAIN_FRAME_ID: return PROTO_MSGS_TELEM_GAIN_LENGTH;
    case PROTO_MSGS_TELEM_IMP_FRAME_ID: return PROTO_MSGS_TELEM_IMP_LENGTH;
    default: return 0u; /* not a firmware-to-rig message */
    }
}

static hal_status_t on_send(void *ctx, uint16_t id, const uint8_t *payload, size_t len)
{
    (void)ctx;
    if (catalogue_length(id) == 0u) {
        fail("the firmware sent an id it has no business sending", id);
    }
    if (len != catalogue_length(id)) {
        fail("a message of the wrong length", id);
    }
    if (id == PROTO_MSGS_COMMAND_FRAME_ID) {
        struct proto_msgs_command_t c;
        if (proto_msgs_command_unpack(&c, payload, len) != 0) {
            fail("COMMAND does not unpack", id);
        }
        /* the device's field rules: core/gen/fw_fuzz.h, generated with its catalogue */
        const char *breach = fw_fuzz_command_breach(&c);
        if (breach != NULL) {
            fail(breach, id);
        }
    }
    return HAL_OK;
}

static void on_message(void *ctx, uint16_t id, const uint8_t *payload, size_t len)
{
    (void)ctx;
    (void)fw_on_message(&fw, id, payload, len, now_us);
}

static void on_error(void *ctx)
{
    (void)ctx;
    fw_on_bad_frame(&fw);
}

static void send_frame(uint16_t id, const uint8_t *payload, size_t len)
{
    uint8_t out[FRAME_MAX_ENCODED];
    const size_t n = frame_encode(id, payload, len, out);
    frame_decoder_feed(&dec, out, n);
}

/* the input, consumed from the front; reads past the end give zeros */
typedef struct {
    const uint8_t *p;
    size_t n;
} input_t;

static uint8_t take(input_t *in)
{
    uint8_t b = 0u;
    if (in->n > 0u) {
        b = *in->p++;
        in->n--;
    }
    return b;
}

static void take_bytes(input_t *in, uint8_t *out, size_t n)
{
    size_t i;
    for (i = 0; i < n; ++i) {
        out[i] = take(in);
    }
}

static const uint16_t rx_ids[] = {PROTO_MSGS_HELLO_FRAME_ID, PROTO_MSGS_PARAM_FRAME_ID,
                                  PROTO_MSGS_WAYPOINT_FRAME_ID, PROTO_MSGS_CONFIG_FRAME_ID,
                                  PROTO_MSGS_SENSOR_FRAME_ID, PROTO_MSGS_CLOCK_FRAME_ID};
static const size_t rx_len[] = {PROTO_MSGS_HELLO_LENGTH, PROTO_MSGS_PARAM_LENGTH,
                                PROTO_MSGS_WAYPOINT_LENGTH, PROTO_MSGS_CONFIG_LENGTH,
                                PROTO_MSGS_SENSOR_LENGTH, PROTO_MSGS_CLOCK_LENGTH};

static void preamble(uint8_t flags, input_t *in)
{
    struct proto_msgs_hello_t h;
    struct proto_msgs_config_t c;
    uint8_t buf[8];
    memset(&h, 0, sizeof(h));
    h.protocol_version = FW_PROTOCOL_VERSION;
    h.tick_rate_hz = 1000u;
    h.pacing = (uint8_t)((flags >> 1) & 1u);
    (void)proto_msgs_hello_pack(buf, &h, sizeof(buf));
    send_frame(PROTO_MSGS_HELLO_FRAME_ID, buf, PROTO_MSGS_HELLO_LENGTH);
    memset(&c, 0, sizeof(c));
    c.controller = (uint8_t)((flags >> 2) & 3u);
    c.control_period_ticks = (uint8_t)(1u + ((flags >> 4) & 3u));
    c.link_timeout_ms = 50u;
    c.bad_frame_limit = 10u;
    c.start = 1u;
    c.telemetry_level = (uint8_t)((flags >> 6) & 1u);
    (void)take(in);
    (void)proto_msgs_config_pack(buf, &c, sizeof(buf));
    send_frame(PROTO_MSGS_CONFIG_FRAME_ID, buf, PROTO_MSGS_CONFIG_LENGTH);
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    static fw_io_t io;
    input_t in;
    uint16_t tick = 0u;
    uint8_t flags;
    in.p = data;
    in.n = size;
    io.ctx = NULL;
    io.send = on_send;
    now_us = 0u;
    memset(&fw, 0, sizeof(fw));
    fw_init(&fw, &io);
    frame_decoder_init(&dec, on_message, on_error, NULL);

    flags = take(&in);
    if (flags & 1u) {
        preamble(flags, &in);
    }
    while (in.n > 0u) {
        const uint8_t op = take(&in);
        uint8_t buf[FRAME_MAX_PAYLOAD > 32u ? FRAME_MAX_PAYLOAD : 32u]; /* raw runs up to 31 bytes */
        size_t n;
        size_t j;
        switch (op & 7u) {
        case 0: /* raw bytes, delimiters and all */
            n = (size_t)(take(&in) & 31u);
            take_bytes(&in, buf, n);
            frame_decoder_feed(&dec, buf, n);
            break;
        case 1: { /* a valid frame of one of the firmware's ids, any payload */
            const size_t k = (size_t)take(&in) % 6u;
            take_bytes(&in, buf, rx_len[k]);
            send_frame(rx_ids[k], buf, rx_len[k]);
            break;
        }
        case 2: { /* a valid frame, any id, any length up to the maximum */
            const uint8_t id = take(&in);
            n = (size_t)(take(&in) % (FRAME_MAX_PAYLOAD + 1u));
            take_bytes(&in, buf, n);
            send_frame(id, buf, n);
            break;
        }
        case 3:   /* SENSOR for the next tick (or a jump), fields from the input */
        case 4: { /* (twice as likely: it is what drives the control step) */
            struct proto_msgs_sensor_t s;
            uint16_t pot[FW_NJ], cur[FW_NJ], ft[6];
            uint8_t deadman = 1u;
            const uint8_t step = take(&in);
            memset(&s, 0, sizeof(s));
            tick = (uint16_t)((tick + ((step & 0x80u) ? (step & 0x7Fu) : 1u)) & 0x0FFFu);
            s.tick = tick;
            s.status = (uint8_t)(take(&in) & ((1u << FW_STATUS_BITS) - 1u));
            /* the pots, then the current sensors, then the device's extras (core/gen/fw_fuzz.h
             * takes what the device has): the orthosis's record is 6 bytes, as it always was */
            for (j = 0; j < FW_NJ; ++j) {
                pot[j] = (uint16_t)(1500u + take(&in) * 4u);
            }
            for (j = 0; j < FW_NJ; ++j) {
                cur[j] = (uint16_t)(1800u + take(&in) * 2u);
            }
#if defined(FW_FT_SENSOR) && FW_FT_SENSOR
            for (j = 0; j < 6u; ++j) {
                ft[j] = (uint16_t)(take(&in) * 16u); /* the whole +-10 V range */
            }
#else
            memset(ft, 0, sizeof(ft));
#endif
#if defined(FW_DEADMAN) && FW_DEADMAN
            deadman = (uint8_t)(take(&in) & 1u);
#endif
            fw_fuzz_sensor(&s, pot, cur, ft, deadman);
            if (proto_msgs_sensor_pack(buf, &s, sizeof(buf)) == (int)PROTO_MSGS_SENSOR_LENGTH) {
                send_frame(PROTO_MSGS_SENSOR_FRAME_ID, buf, PROTO_MSGS_SENSOR_LENGTH);
            }
            now_us += 1000u;
            break;
        }
        case 5: { /* PARAM: a small id and a value of any bit pattern (NaN, inf, huge) */
            struct proto_msgs_param_t pm;
            uint32_t bits;
            const uint8_t pick = take(&in);
            /* one of the catalogue's ids mostly (core/gen/fw_fuzz.h), a small one of any now and then */
            pm.param_id = (pick & 0x80u) ? (uint16_t)(pick & 0x3Fu)
                                         : fw_fuzz_param_ids[(size_t)pick % FW_FUZZ_PARAM_IDS];
            take_bytes(&in, buf, 4u);
            bits = (uint32_t)buf[0] | ((uint32_t)buf[1] << 8) | ((uint32_t)buf[2] << 16) |
                   ((uint32_t)buf[3] << 24);
            memcpy(&pm.value, &bits, sizeof(pm.value));
            if (proto_msgs_param_pack(buf, &pm, sizeof(buf)) == (int)PROTO_MSGS_PARAM_LENGTH) {
                send_frame(PROTO_MSGS_PARAM_FRAME_ID, buf, PROTO_MSGS_PARAM_LENGTH);
            }
            break;
        }
        case 6: /* the port's clock runs on: the wall-clock watchdogs */
            now_us += (uint32_t)take(&in) * (uint32_t)take(&in) * 100u;
            fw_poll(&fw, now_us);
            break;
        default: /* the preamble again, mid-stream */
            preamble(take(&in), &in);
            break;
        }
    }
    /* the firmware's own state must be consistent too */
    if (fw.state != FW_STATE_IDLE && fw.state != FW_STATE_RUN && fw.state != FW_STATE_SAFE) {
        fail("state out of range", 0u);
    }
    if (fw.state != FW_STATE_RUN && fw.enable != 0u) {
        fail("a bridge enabled outside RUN", 0u);
    }
    return 0;
}

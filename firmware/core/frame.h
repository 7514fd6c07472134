/*
 * Serial framing of catalogue messages (docs/protocol.md):
 *     COBS(id || payload || CRC-16) 0x00
 * id is one byte (every catalogue id is below 0x100); the CRC is
 * CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF) over id || payload, sent
 * low byte first. A decoder resynchronises at the next 0x00 after garbage.
 *
 * Noise (docs/protocol.md): every non-empty run of bytes between two 0x00 is
 * one frame, good or bad. A run longer than FRAME_MAX_ENCODED is one bad
 * frame, counted when its byte FRAME_MAX_ENCODED + 1 arrives; the bytes up to
 * the next 0x00 belong to it. The decoder works byte by byte, so the frames
 * and the count depend only on the bytes, never on how they are split into
 * calls of frame_decoder_feed.
 */
#ifndef FRAME_H
#define FRAME_H

#include <stddef.h>
#include <stdint.h>

/* a device whose longest message is over 16 bytes (more than 4 joints) sets the limit to 32 in
 * its generated header (docs/protocol.md, "Joint count") */
#include "gen/fw_joints.h"
#ifndef FRAME_MAX_PAYLOAD
#define FRAME_MAX_PAYLOAD 16u
#endif
/* id + payload + crc, COBS overhead (1 byte per 254), delimiter */
#define FRAME_MAX_ENCODED (1u + FRAME_MAX_PAYLOAD + 2u + 2u + 1u)

typedef void (*frame_on_message_t)(void *ctx, uint16_t id, const uint8_t *payload, size_t len);
typedef void (*frame_on_error_t)(void *ctx);

typedef struct {
    uint8_t buf[FRAME_MAX_ENCODED];
    size_t n;
    int overflow;    /* inside an overlong run (counted): skipping to the next 0x00 */
    frame_on_message_t on_message;
    frame_on_error_t on_error;
    void *ctx;
    uint32_t frames;
    uint32_t errors;
} frame_decoder_t;

uint16_t frame_crc16(const uint8_t *data, size_t len);
/* Encodes one message into out (at least FRAME_MAX_ENCODED bytes).
 * Returns the encoded length including the delimiter, or 0 if len is too long. */
size_t frame_encode(uint16_t id, const uint8_t *payload, size_t len, uint8_t *out);
void frame_decoder_init(frame_decoder_t *d, frame_on_message_t on_message,
                        frame_on_error_t on_error, void *ctx);
void frame_decoder_feed(frame_decoder_t *d, const uint8_t *data, size_t len);

#endif /* FRAME_H */

/*
 * SLCAN (Lawicel) framing for the host port: the catalogue's messages as
 * classic CAN data frames written "tIIIL<data hex>\r", and the adapter
 * commands python-can's slcan interface sends (C close, O/L open, S<n>
 * bitrate, Y<n> data bitrate, V version, an empty line), each answered
 * with "\r" (V with "V1013\r"). A line that does not parse is a bad frame,
 * as a CRC error would be on a real bus.
 */
#ifndef SLCAN_H
#define SLCAN_H

#include <stddef.h>
#include <stdint.h>

#define SLCAN_MAX_LINE 32u

typedef void (*slcan_on_message_t)(void *ctx, uint16_t id, const uint8_t *payload, size_t len);
typedef void (*slcan_on_error_t)(void *ctx);
typedef void (*slcan_reply_t)(void *ctx, const char *text);

typedef struct {
    char line[SLCAN_MAX_LINE + 1u];
    size_t n;
    int overflow;
    int open;
    slcan_on_message_t on_message;
    slcan_on_error_t on_error;
    slcan_reply_t reply;
    void *ctx;
} slcan_decoder_t;

void slcan_init(slcan_decoder_t *d, slcan_on_message_t on_message, slcan_on_error_t on_error,
                slcan_reply_t reply, void *ctx);
void slcan_feed(slcan_decoder_t *d, const uint8_t *data, size_t len);
/* Encodes one frame, "\r" included; returns its length, or 0 if it does not fit. */
size_t slcan_encode(uint16_t id, const uint8_t *payload, size_t len, char *out, size_t cap);

#endif /* SLCAN_H */

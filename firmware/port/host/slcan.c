#include "slcan.h"

static int hexval(char c)
{
    if (c >= '0' && c <= '9') {
        return c - '0';
    }
    if (c >= 'A' && c <= 'F') {
        return c - 'A' + 10;
    }
    if (c >= 'a' && c <= 'f') {
        return c - 'a' + 10;
    }
    return -1;
}

void slcan_init(slcan_decoder_t *d, slcan_on_message_t on_message, slcan_on_error_t on_error,
                slcan_reply_t reply, void *ctx)
{
    d->n = 0u;
    d->overflow = 0;
    d->open = 0;
    d->on_message = on_message;
    d->on_error = on_error;
    d->reply = reply;
    d->ctx = ctx;
}

static void line_done(slcan_decoder_t *d)
{
    const char *s = d->line;
    const size_t n = d->n;
    if (n == 0u) {
        d->reply(d->ctx, "\r");
        return;
    }
    switch (s[0]) {
    case 'C': d->open = 0; d->reply(d->ctx, "\r"); return;
    case 'O': case 'L': d->open = 1; d->reply(d->ctx, "\r"); return;
    case 'S': case 'Y': case 's': d->reply(d->ctx, "\r"); return;
    case 'V': d->reply(d->ctx, "V1013\r"); return;
    case 't': {
        uint8_t payload[8];
        int id = 0, dlc, i;
        if (n < 5u) {
            break;
        }
        for (i = 1; i <= 3; ++i) {
            const int h = hexval(s[i]);
            if (h < 0) {
                goto bad;
            }
            id = id * 16 + h;
        }
        dlc = hexval(s[4]);
        if (dlc < 0 || dlc > 8 || n != (size_t)(5 + 2 * dlc)) {
            break;
        }
        for (i = 0; i < dlc; ++i) {
            const int hi = hexval(s[5 + 2 * i]), lo = hexval(s[6 + 2 * i]);
            if (hi < 0 || lo < 0) {
                goto bad;
            }
            payload[i] = (uint8_t)(hi * 16 + lo);
        }
        if (d->open && d->on_message != 0) {
            d->on_message(d->ctx, (uint16_t)id, payload, (size_t)dlc);
        }
        return;
    }
    default: break;
    }
bad:
    if (d->on_error != 0) {
        d->on_error(d->ctx);
    }
}

void slcan_feed(slcan_decoder_t *d, const uint8_t *data, size_t len)
{
    size_t i;
    for (i = 0; i < len; ++i) {
        const char c = (char)data[i];
        if (c == '\r' || c == '\n') {
            if (d->overflow) {
                if (d->on_error != 0) {
                    d->on_error(d->ctx);
                }
            } else {
                d->line[d->n] = '\0';
                line_done(d);
            }
            d->n = 0u;
            d->overflow = 0;
        } else if (d->n < SLCAN_MAX_LINE) {
            d->line[d->n++] = c;
        } else {
            d->overflow = 1;
        }
    }
}

size_t slcan_encode(uint16_t id, const uint8_t *payload, size_t len, char *out, size_t cap)
{
    static const char HEX[] = "0123456789ABCDEF";
    size_t o = 0, i;
    if (len > 8u || id > 0x7FFu || cap < 6u + 2u * len) {
        return 0u;
    }
    out[o++] = 't';
    out[o++] = HEX[(id >> 8) & 0xFu];
    out[o++] = HEX[(id >> 4) & 0xFu];
    out[o++] = HEX[id & 0xFu];
    out[o++] = HEX[len & 0xFu];
    for (i = 0; i < len; ++i) {
        out[o++] = HEX[(payload[i] >> 4) & 0xFu];
        out[o++] = HEX[payload[i] & 0xFu];
    }
    out[o++] = '\r';
    return o;
}

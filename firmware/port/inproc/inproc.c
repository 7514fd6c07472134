/*
 * In-process port (the SIL tier): the portable core and the serial framing,
 * with no process, no pty and no system call. The rig loads this file's
 * shared library (build/host/libfwcore.so) and hands it the bytes it would
 * have written to the pty; the answers come back as the bytes the host port
 * would have written. Everything else -- the frame decoder, fw_on_message,
 * fw_poll, the framing of the answers -- is the code the host and ARM ports
 * run, so frames, link faults and the firmware's reactions are those of the
 * pty tier byte for byte.
 *
 *     inproc_t *h = malloc(inproc_sizeof());
 *     inproc_init(h);
 *     n = inproc_io(h, rx, rx_len, now_us, tx, tx_cap);   // tx holds n bytes
 *
 * A stall (firmware:stall) is the rig not calling inproc_io; the bytes that
 * arrive meanwhile wait in the rig, as they would in a stopped process's tty
 * buffer. The firmware's events (hello, safe state, ...) are kept in a ring
 * that the rig reads as the firmware's stderr.
 */
#include <stddef.h>
#include <stdint.h>
#include <string.h>

#include "../../core/frame.h"
#include "../../core/fw.h"

#define INPROC_EVENTS 16u

typedef struct {
    uint8_t ev;
    uint32_t tick;
    uint32_t faults; /* fw_faults_t, whatever its width (the joint count sets it) */
} inproc_event_t;

typedef struct {
    fw_t fw;
    fw_io_t io;
    frame_decoder_t dec;
    uint8_t *out;
    size_t out_n;
    size_t out_cap;
    uint32_t dropped;       /* answers that did not fit in the caller's buffer */
    uint32_t now_us;
    inproc_event_t events[INPROC_EVENTS];
    uint32_t n_events;      /* total; the ring keeps the newest INPROC_EVENTS */
} inproc_t;

size_t inproc_sizeof(void);
void inproc_init(inproc_t *h);
size_t inproc_io(inproc_t *h, const uint8_t *in, size_t n, uint32_t now_us, uint8_t *out, size_t cap);
uint32_t inproc_events(const inproc_t *h, uint32_t since, uint8_t *ev, uint32_t *tick, uint32_t *faults,
                       uint32_t cap);
uint32_t inproc_dropped(const inproc_t *h);

static hal_status_t inproc_send(void *ctx, uint16_t id, const uint8_t *payload, size_t len)
{
    inproc_t *h = (inproc_t *)ctx;
    if (h->out == NULL || h->out_n + FRAME_MAX_ENCODED > h->out_cap) {
        h->dropped++;
        return HAL_ERR_FULL;
    }
    h->out_n += frame_encode(id, payload, len, &h->out[h->out_n]);
    return HAL_OK;
}

static void on_frame(void *ctx, uint16_t id, const uint8_t *payload, size_t len)
{
    inproc_t *h = (inproc_t *)ctx;
    (void)fw_on_message(&h->fw, id, payload, len, h->now_us);
}

static void on_frame_error(void *ctx)
{
    inproc_t *h = (inproc_t *)ctx;
    fw_on_bad_frame(&h->fw);
}

static void on_event(void *ctx, fw_event_t ev, uint32_t tick, fw_faults_t faults)
{
    inproc_t *h = (inproc_t *)ctx;
    inproc_event_t *e = &h->events[h->n_events % INPROC_EVENTS];
    e->ev = (uint8_t)ev;
    e->tick = tick;
    e->faults = faults;
    h->n_events++;
}

size_t inproc_sizeof(void)
{
    return sizeof(inproc_t);
}

void inproc_init(inproc_t *h)
{
    memset(h, 0, sizeof(*h));
    h->io.ctx = h;
    h->io.send = inproc_send;
    fw_init(&h->fw, &h->io);
    h->fw.on_event = on_event;
    h->fw.event_ctx = h;
    frame_decoder_init(&h->dec, on_frame, on_frame_error, h);
}

size_t inproc_io(inproc_t *h, const uint8_t *in, size_t n, uint32_t now_us, uint8_t *out, size_t cap)
{
    h->out = out;
    h->out_n = 0u;
    h->out_cap = cap;
    h->now_us = now_us;
    if (n > 0u) {
        frame_decoder_feed(&h->dec, in, n);
    }
    fw_poll(&h->fw, now_us);
    h->out = NULL;
    return h->out_n;
}

/* Copies the events numbered since..n_events-1 still in the ring; returns n_events. */
uint32_t inproc_events(const inproc_t *h, uint32_t since, uint8_t *ev, uint32_t *tick, uint32_t *faults,
                       uint32_t cap)
{
    uint32_t first = h->n_events > INPROC_EVENTS ? h->n_events - INPROC_EVENTS : 0u;
    uint32_t i;
    uint32_t j = 0u;
    if (since > first) {
        first = since;
    }
    for (i = first; i < h->n_events && j < cap; ++i, ++j) {
        const inproc_event_t *e = &h->events[i % INPROC_EVENTS];
        ev[j] = e->ev;
        tick[j] = e->tick;
        faults[j] = e->faults;
    }
    return h->n_events;
}

uint32_t inproc_dropped(const inproc_t *h)
{
    return h->dropped;
}

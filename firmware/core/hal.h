/*
 * The only interface between the portable core and a port.
 *
 * The core never reads a clock or touches a device: time is passed in as
 * arguments (microseconds of the port's monotonic clock) and every
 * outgoing message goes through the callback below. A port implements
 * fw_io_t (serial framing, CAN, ...) and calls fw_on_message(),
 * fw_on_bad_frame() and fw_poll() from its main loop or interrupts.
 */
#ifndef HAL_H
#define HAL_H

#include <stddef.h>
#include <stdint.h>

typedef enum {
    HAL_OK = 0,
    HAL_ERR_FULL = -1, /* output buffer or mailbox full: message dropped */
    HAL_ERR_IO = -2    /* the link failed */
} hal_status_t;

typedef struct {
    void *ctx;
    /*
     * Queue one catalogue message (id from the DBC, payload of its DBC
     * length) for transmission. Must not block for longer than a tick.
     */
    hal_status_t (*send)(void *ctx, uint16_t id, const uint8_t *payload, size_t len);
} fw_io_t;

#endif /* HAL_H */

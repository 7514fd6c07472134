/*
 * QEMU port (mps2-an386, Cortex-M4F): the portable core on bare metal,
 * talking the serial framing (docs/protocol.md) on UART0 (uart.c, orthosis.elf)
 * or in datagrams on the LAN9118 Ethernet controller (eth.c, orthosis-eth.elf,
 * the faster link under emulation). The rig starts qemu-system-arm with the
 * link on its pty or its UDP socket and UART1 on a log file (rig/targets.py);
 * see docs/qemu.md.
 *
 * Main loop: decode what the RX interrupt has queued, run the wall-clock
 * watchdog, send what was queued (link_flush), then sleep (WFI) until the next
 * interrupt: received data or the 1 kHz SysTick. Outgoing messages are framed
 * into the link's TX buffer (the UART's TX interrupt drains its ring; the
 * LAN9118's datagram leaves at link_flush).
 *
 * Measurement: every SENSOR that makes the core answer with a COMMAND is
 * one control step; the port times fw_on_message() for it on the 25 MHz
 * counter. Every STATS_EVERY steps, and on every event, one console line
 * reports the step count, the summed and the largest step time in counts,
 * the stack's high-water mark and the RX overruns (parsed by rig/targets.py).
 */
#include <stdint.h>

#include "../../core/frame.h"
#include "../../core/fw.h"
#include "../../core/gen/proto_msgs.h"
#include "mps2.h"
#include "port.h"

#define STATS_EVERY 1000u

typedef struct {
    fw_t fw;
    int commanded;     /* a COMMAND went out during the current message */
    uint32_t steps;
    uint64_t step_counts;
    uint32_t step_counts_max;
} port_t;

static port_t g;

static hal_status_t port_send(void *ctx, uint16_t id, const uint8_t *payload, size_t len)
{
    port_t *p = (port_t *)ctx;
    uint8_t enc[FRAME_MAX_ENCODED];
    const size_t n = frame_encode(id, payload, len, enc);
    if (n == 0u) {
        return HAL_ERR_IO;
    }
    if (id == PROTO_MSGS_COMMAND_FRAME_ID) {
        p->commanded = 1;
    }
    return link_write(enc, n) == n ? HAL_OK : HAL_ERR_FULL;
}

static void on_frame(void *ctx, uint16_t id, const uint8_t *payload, size_t len)
{
    port_t *p = (port_t *)ctx;
    const uint64_t c0 = clock_counts();
    p->commanded = 0;
    (void)fw_on_message(&p->fw, id, payload, len, (uint32_t)(c0 / (MPS2_SYSCLK_HZ / 1000000u)));
    if (id == PROTO_MSGS_SENSOR_FRAME_ID && p->commanded) {
        const uint32_t d = (uint32_t)(clock_counts() - c0);
        p->steps += 1u;
        p->step_counts += d;
        if (d > p->step_counts_max) {
            p->step_counts_max = d;
        }
    }
}

static void on_frame_error(void *ctx)
{
    port_t *p = (port_t *)ctx;
    fw_on_bad_frame(&p->fw);
}

static void report(const port_t *p)
{
    console_puts("orthosis: stats steps=");
    console_u32(p->steps);
    console_puts(" controller=");
    console_u32(p->fw.controller);
    console_puts(" step_counts=");
    /* saturates: a run of 2^32 counts (172 s of emulated compute) is far beyond the tests */
    console_u32((uint32_t)(p->step_counts > 0xFFFFFFFFu ? 0xFFFFFFFFu : p->step_counts));
    console_puts(" step_counts_max=");
    console_u32(p->step_counts_max);
    console_puts(" count_hz=");
    console_u32(MPS2_SYSCLK_HZ);
    console_puts(" stack=");
    console_u32(stack_high_water());
    console_puts("/");
    console_u32(stack_size());
    console_puts(" rx_overruns=");
    console_u32(link_rx_overruns());
    console_puts(" bad_frames=");
    console_u32(p->fw.bad_frames);
    console_puts("\n");
}

static void on_event(void *ctx, fw_event_t ev, uint32_t tick, fw_faults_t faults)
{
    const port_t *p = (const port_t *)ctx;
    static const char *const names[] = {"hello", "config accepted", "config rejected",
                                        "safe state entered", "safe state left"};
    console_puts("orthosis: ");
    console_puts(names[ev]);
    console_puts(" at tick ");
    console_u32(tick);
    console_puts(" (faults 0x");
    console_hex(faults, 4u);
    console_puts(")\n");
    if (ev != FW_EV_HELLO) {
        report(p);
    }
}

int main(void)
{
    static frame_decoder_t dec;
    static fw_io_t io;
    uint32_t next_report = STATS_EVERY;

    console_init();
    clock_init();
    io.ctx = &g;
    io.send = port_send;
    fw_init(&g.fw, &io);
    g.fw.on_event = on_event;
    g.fw.event_ctx = &g;
    frame_decoder_init(&dec, on_frame, on_frame_error, &g);
    console_puts("orthosis: firmware ");
    console_u32(FW_VERSION_MAJOR);
    console_puts(".");
    console_u32(FW_VERSION_MINOR);
    console_puts(".");
    console_u32(FW_VERSION_PATCH);
    console_puts(", protocol ");
    console_u32(FW_PROTOCOL_VERSION);
    console_puts(", ");
    console_puts(link_description);
    console_puts(" (mps2-an386, Cortex-M4F)\n");
    link_init();
    irq_enable();

    for (;;) {
        uint8_t buf[64];
        size_t n;
        while ((n = link_read(buf, sizeof(buf))) > 0u) {
            frame_decoder_feed(&dec, buf, n);
        }
        fw_poll(&g.fw, clock_us());
        if (g.steps >= next_report) {
            report(&g);
            next_report = g.steps + STATS_EVERY;
        }
        link_flush(); /* this pass's answers leave together (one datagram on the LAN9118) */
        /* sleep unless a byte came in meanwhile; WFI wakes on a pending interrupt
         * even with interrupts masked, which closes the check-then-sleep race */
        irq_disable();
        if (!link_rx_pending()) {
            wait_for_interrupt();
        }
        irq_enable();
    }
}

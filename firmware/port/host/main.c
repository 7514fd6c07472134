/*
 * Host port: the portable core on Linux, talking the serial framing over a
 * pty (or any tty) given on the command line. The rig creates the pty pair
 * and passes the slave's path:
 *
 *     orthosis --device /dev/pts/7 [--quiet]
 *     orthosis --fd 3 --protocol slcan [--quiet]
 *
 * --protocol serial (default) is COBS+CRC framing (docs/protocol.md); slcan
 * carries the same messages as CAN frames in Lawicel text (slcan.h), the way
 * python-can's slcan interface talks to a USB-CAN adapter. --fd uses an
 * already open descriptor (the rig passes the master side of a pty).
 *     orthosis --socketcan can0 [--quiet]
 * uses a Linux SocketCAN interface directly (built where <linux/can.h> exists);
 * the controller code does not change, only the transport.
 *
 * Clock: CLOCK_MONOTONIC, used only by the wall-clock watchdog (fw_poll);
 * the control loop is driven by the rig's ticks. Exits 0 when the rig
 * closes the link or on SIGTERM/SIGINT, 2 on bad usage, 3 when the device
 * cannot be opened, 4 on an I/O error.
 */
#define _POSIX_C_SOURCE 200809L
#define _DEFAULT_SOURCE

#include <errno.h>
#include <fcntl.h>
#include <poll.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>
#ifdef __linux__
#include <sys/prctl.h>
#endif
#if defined(__linux__) && defined(__has_include)
#if __has_include(<linux/can.h>) && __has_include(<linux/can/raw.h>)
#define HAVE_SOCKETCAN 1
#include <linux/can.h>
#include <linux/can/raw.h>
#include <net/if.h>
#include <sys/ioctl.h>
#include <sys/socket.h>
#endif
#endif

#include "../../core/frame.h"
#include "../../core/fw.h"
#include "slcan.h"

typedef struct {
    int fd;
    uint8_t tx[2048];
    size_t tx_n;
    fw_t fw;
    int quiet;
    int slcan;
    int socketcan;
} host_t;

static volatile sig_atomic_t g_stop = 0;

static void on_signal(int sig)
{
    (void)sig;
    g_stop = 1;
}

static uint32_t now_us(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (uint32_t)((uint64_t)ts.tv_sec * 1000000u + (uint64_t)ts.tv_nsec / 1000u);
}

static hal_status_t host_send(void *ctx, uint16_t id, const uint8_t *payload, size_t len)
{
    host_t *h = (host_t *)ctx;
    if (h->tx_n + 32u > sizeof(h->tx)) {
        return HAL_ERR_FULL;
    }
#ifdef HAVE_SOCKETCAN
    if (h->socketcan) {
        struct can_frame cf;
        memset(&cf, 0, sizeof(cf));
        cf.can_id = id;
        cf.can_dlc = (uint8_t)len;
        memcpy(cf.data, payload, len);
        return write(h->fd, &cf, sizeof(cf)) == (ssize_t)sizeof(cf) ? HAL_OK : HAL_ERR_IO;
    }
#endif
    if (h->slcan) {
        h->tx_n += slcan_encode(id, payload, len, (char *)&h->tx[h->tx_n], sizeof(h->tx) - h->tx_n);
    } else {
        h->tx_n += frame_encode(id, payload, len, &h->tx[h->tx_n]);
    }
    return HAL_OK;
}

static int flush_tx(host_t *h)
{
    size_t off = 0;
    while (off < h->tx_n) {
        const ssize_t w = write(h->fd, &h->tx[off], h->tx_n - off);
        if (w < 0) {
            if (errno == EINTR || errno == EAGAIN) {
                continue;
            }
            return -1;
        }
        off += (size_t)w;
    }
    h->tx_n = 0;
    return 0;
}

static void on_frame(void *ctx, uint16_t id, const uint8_t *payload, size_t len)
{
    host_t *h = (host_t *)ctx;
    /* CAN acceptance filter: on a bus, frames of other nodes (ids outside the catalogue's
     * 0x010-0x07f) are not addressed to us and are not errors */
    if (h->slcan && (id < 0x010u || id > 0x07Fu)) {
        return;
    }
    (void)fw_on_message(&h->fw, id, payload, len, now_us());
}

static void on_slcan_reply(void *ctx, const char *text)
{
    host_t *h = (host_t *)ctx;
    size_t n = strlen(text);
    if (h->tx_n + n <= sizeof(h->tx)) {
        memcpy(&h->tx[h->tx_n], text, n);
        h->tx_n += n;
    }
}

static void on_frame_error(void *ctx)
{
    host_t *h = (host_t *)ctx;
    fw_on_bad_frame(&h->fw);
}

static void on_event(void *ctx, fw_event_t ev, uint32_t tick, fw_faults_t faults)
{
    const host_t *h = (const host_t *)ctx;
    static const char *const names[] = {"hello", "config accepted", "config rejected",
                                        "safe state entered", "safe state left"};
    if (!h->quiet || ev == FW_EV_SAFE_ENTER || ev == FW_EV_CONFIG_REJECTED) {
        fprintf(stderr, "orthosis: %s at tick %lu (faults 0x%04x)\n", names[ev],
                (unsigned long)tick, (unsigned)faults);
    }
}

static int open_device(const char *path)
{
    struct termios tio;
    const int fd = open(path, O_RDWR | O_NOCTTY);
    if (fd < 0) {
        return -1;
    }
    if (tcgetattr(fd, &tio) == 0) {
        cfmakeraw(&tio);
        tio.c_cc[VMIN] = 1;
        tio.c_cc[VTIME] = 0;
        (void)tcsetattr(fd, TCSANOW, &tio);
    }
    return fd;
}

int main(int argc, char **argv)
{
    static host_t h;
    static frame_decoder_t dec;
    static slcan_decoder_t sdec;
    fw_io_t io;
    const char *device = NULL;
    const char *can_iface = NULL;
    int fd_arg = -1;
    struct sigaction sa;
    int i;

    for (i = 1; i < argc; ++i) {
        if (strcmp(argv[i], "--device") == 0 && i + 1 < argc) {
            device = argv[++i];
        } else if (strcmp(argv[i], "--socketcan") == 0 && i + 1 < argc) {
            can_iface = argv[++i];
        } else if (strcmp(argv[i], "--fd") == 0 && i + 1 < argc) {
            fd_arg = atoi(argv[++i]);
        } else if (strcmp(argv[i], "--protocol") == 0 && i + 1 < argc) {
            const char *proto = argv[++i];
            if (strcmp(proto, "slcan") == 0) {
                h.slcan = 1;
            } else if (strcmp(proto, "serial") != 0) {
                fprintf(stderr, "orthosis: unknown protocol %s (serial, slcan)\n", proto);
                return 2;
            }
        } else if (strcmp(argv[i], "--quiet") == 0) {
            h.quiet = 1;
        } else {
            fprintf(stderr, "usage: %s (--device PATH | --fd N) [--protocol serial|slcan] [--quiet]\n",
                    argv[0]);
            return 2;
        }
    }
    if (can_iface != NULL) {
#ifdef HAVE_SOCKETCAN
        struct ifreq ifr;
        struct sockaddr_can addr;
        const int sfd = socket(PF_CAN, SOCK_RAW, CAN_RAW);
        if (sfd < 0) {
            fprintf(stderr, "orthosis: SocketCAN: %s\n", strerror(errno));
            return 3;
        }
        memset(&ifr, 0, sizeof(ifr));
        strncpy(ifr.ifr_name, can_iface, IFNAMSIZ - 1);
        memset(&addr, 0, sizeof(addr));
        if (ioctl(sfd, SIOCGIFINDEX, &ifr) < 0) {
            fprintf(stderr, "orthosis: SocketCAN interface %s: %s\n", can_iface, strerror(errno));
            return 3;
        }
        addr.can_family = AF_CAN;
        addr.can_ifindex = ifr.ifr_ifindex;
        if (bind(sfd, (struct sockaddr *)&addr, sizeof(addr)) < 0) {
            fprintf(stderr, "orthosis: SocketCAN bind %s: %s\n", can_iface, strerror(errno));
            return 3;
        }
        fd_arg = sfd;
        h.socketcan = 1;
#else
        fprintf(stderr, "orthosis: built without SocketCAN (<linux/can.h> not found)\n");
        return 2;
#endif
    }
    if (device == NULL && fd_arg < 0) {
        fprintf(stderr, "usage: %s (--device PATH | --fd N) [--protocol serial|slcan] [--quiet]\n", argv[0]);
        return 2;
    }
#ifdef __linux__
    /* never outlive the rig */
    (void)prctl(PR_SET_PDEATHSIG, SIGTERM);
#endif
    memset(&sa, 0, sizeof(sa));
    sa.sa_handler = on_signal;
    sigaction(SIGTERM, &sa, NULL);
    sigaction(SIGINT, &sa, NULL);

    h.fd = fd_arg >= 0 ? fd_arg : open_device(device);
    if (h.fd < 0) {
        fprintf(stderr, "orthosis: cannot open %s: %s\n", device, strerror(errno));
        return 3;
    }
    io.ctx = &h;
    io.send = host_send;
    fw_init(&h.fw, &io);
    h.fw.on_event = on_event;
    h.fw.event_ctx = &h;
    frame_decoder_init(&dec, on_frame, on_frame_error, &h);
    slcan_init(&sdec, on_frame, on_frame_error, on_slcan_reply, &h);
    if (!h.quiet) {
        fprintf(stderr, "orthosis: firmware %u.%u.%u, protocol %u, %s on %s\n", FW_VERSION_MAJOR,
                FW_VERSION_MINOR, FW_VERSION_PATCH, FW_PROTOCOL_VERSION, h.slcan ? "slcan" : "serial",
                device ? device : "an inherited descriptor");
    }

    while (!g_stop) {
        struct pollfd pfd;
        int r;
        pfd.fd = h.fd;
        pfd.events = POLLIN;
        pfd.revents = 0;
        r = poll(&pfd, 1, 1);
        if (r < 0) {
            if (errno == EINTR) {
                continue;
            }
            fprintf(stderr, "orthosis: poll: %s\n", strerror(errno));
            return 4;
        }
        if (r > 0 && (pfd.revents & POLLIN)) {
            uint8_t buf[512];
            const ssize_t n = read(h.fd, buf, sizeof(buf));
            if (n > 0) {
#ifdef HAVE_SOCKETCAN
                if (h.socketcan && (size_t)n >= sizeof(struct can_frame)) {
                    struct can_frame cf;
                    memcpy(&cf, buf, sizeof(cf));
                    if (!(cf.can_id & (CAN_EFF_FLAG | CAN_RTR_FLAG | CAN_ERR_FLAG)) && cf.can_dlc <= 8u) {
                        on_frame(&h, (uint16_t)(cf.can_id & CAN_SFF_MASK), cf.data, cf.can_dlc);
                    }
                } else
#endif
                if (h.slcan) {
                    slcan_feed(&sdec, buf, (size_t)n);
                } else {
                    frame_decoder_feed(&dec, buf, (size_t)n);
                }
            } else if (n == 0 || errno == EIO) {
                break; /* the rig closed its end */
            } else if (errno != EINTR && errno != EAGAIN) {
                fprintf(stderr, "orthosis: read: %s\n", strerror(errno));
                return 4;
            }
        } else if (r > 0 && (pfd.revents & (POLLHUP | POLLERR))) {
            break;
        }
        fw_poll(&h.fw, now_us());
        if (h.tx_n > 0u && flush_tx(&h) != 0) {
            if (errno == EIO) {
                break;
            }
            fprintf(stderr, "orthosis: write: %s\n", strerror(errno));
            return 4;
        }
    }
    if (!h.quiet) {
        fprintf(stderr, "orthosis: link closed, %lu bad frames, exiting\n",
                (unsigned long)h.fw.bad_frames);
    }
    close(h.fd);
    return 0;
}

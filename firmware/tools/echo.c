/*
 * Trivial echo over a tty: the floor of a pty round trip for `rig bench`.
 *     echo --device PATH
 */
#define _POSIX_C_SOURCE 200809L
#define _DEFAULT_SOURCE
#include <fcntl.h>
#include <stdio.h>
#include <string.h>
#include <termios.h>
#include <unistd.h>
#ifdef __linux__
#include <signal.h>
#include <sys/prctl.h>
#endif

int main(int argc, char **argv)
{
    struct termios tio;
    unsigned char buf[512];
    int fd;
    if (argc != 3 || strcmp(argv[1], "--device") != 0) {
        fprintf(stderr, "usage: %s --device PATH\n", argv[0]);
        return 2;
    }
#ifdef __linux__
    (void)prctl(PR_SET_PDEATHSIG, SIGTERM);
#endif
    fd = open(argv[2], O_RDWR | O_NOCTTY);
    if (fd < 0) {
        perror("open");
        return 3;
    }
    if (tcgetattr(fd, &tio) == 0) {
        cfmakeraw(&tio);
        (void)tcsetattr(fd, TCSANOW, &tio);
    }
    for (;;) {
        const ssize_t n = read(fd, buf, sizeof(buf));
        if (n <= 0) {
            break;
        }
        if (write(fd, buf, (size_t)n) != n) {
            break;
        }
    }
    close(fd);
    return 0;
}

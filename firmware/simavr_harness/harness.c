/* simavr harness for the thruster_link firmware (issue #22).
 *
 * Runs the compiled sketch on a simulated ATmega2560 at 16 MHz, bridges UART0 to a pty and
 * reports, on stdout, one line per event with the simulated MCU clock (cycles):
 *
 *   H <f_cpu> <mcu>                  header (after simavr's own "Loaded …" lines)
 *   PTY <path>                       the pty's slave path (only when the harness made the pty)
 *   P <cycle> <pin> <width_cycles>   a pulse on an RC pin (3 5 6 servos, 9 10 11 ESCs) whose
 *                                    width differs from the last reported one for that pin
 *                                    by more than --tolerance cycles (first pulse: always;
 *                                    --tolerance 0: every pulse);
 *                                    <cycle> is its falling edge
 *   T <cycle> <hex>                  a byte the firmware wrote to UART0 (with --trace-uart)
 *   R <cycle> <hex>                  a byte handed to UART0's receiver (with --trace-uart)
 *   C <cycle>                        the clock, every --clock-ms of MCU time
 *   X <cycle> <state>                the core stopped (done / crashed): the harness exits 3
 *
 * Usage: simavr_harness [--fd N] [--speed S] [--trace-uart] [--tolerance CYC]
 *                       [--clock-ms MS] [--max-ms MS] firmware.elf
 *   --fd N     use the already open pty master N (the Python side owns the pty);
 *              without it the harness opens one and prints its path
 *   --speed S  MCU time per wall time: 1 = real time (the default), 0 = as fast as possible;
 *              the MCU never runs ahead of it, and a lag of more than 50 ms (a starved
 *              host) is dropped rather than caught up in a burst
 *   --max-ms   stop after that much MCU time (exit 0)
 *
 * Input from the pty goes to the UART's receiver only while the simulated UART signals
 * room (XON/XOFF of its input fifo), and simavr paces it at the programmed baud rate, so
 * the firmware sees a serial line, not a burst. It ends on SIGTERM or SIGINT.
 */
#define _GNU_SOURCE
#include <errno.h>
#include <fcntl.h>
#include <signal.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include <avr_extint.h>
#include <avr_ioport.h>
#include <avr_uart.h>
#include <sim_avr.h>
#include <sim_elf.h>
#include <sim_irq.h>

#define F_CPU 16000000UL

struct rc_pin {
    int arduino_pin;
    char port;
    int bit;
    uint64_t rise;      /* cycle of the last rising edge, 0: none yet */
    int64_t reported;   /* last reported width, -1: none */
};

/* Arduino Mega pins (variants/mega/pins_arduino.h): 3 = PE5, 5 = PE3, 6 = PH3,
 * 9 = PH6, 10 = PB4, 11 = PB5 */
static struct rc_pin pins[] = {
    {3, 'E', 5, 0, -1}, {5, 'E', 3, 0, -1}, {6, 'H', 3, 0, -1},
    {9, 'H', 6, 0, -1}, {10, 'B', 4, 0, -1}, {11, 'B', 5, 0, -1},
};
#define NPINS (sizeof(pins) / sizeof(pins[0]))

static avr_t *avr;
static int pty_fd = -1;
static int trace_uart = 0;
static int64_t tolerance = 8; /* cycles (0.5 us) */
static int xoff = 0;
static avr_irq_t *uart_input;
static volatile sig_atomic_t quit = 0;

/* bytes from the firmware, written to the pty at the end of each slice */
static uint8_t txbuf[4096];
static size_t txlen = 0;
/* bytes from the pty, not yet accepted by the UART */
static uint8_t rxbuf[4096];
static size_t rxhead = 0, rxlen = 0;

static void flush_tx(void)
{
    size_t off = 0;
    while (off < txlen) {
        ssize_t n = write(pty_fd, txbuf + off, txlen - off);
        if (n < 0) {
            if (errno == EINTR)
                continue;
            break; /* EAGAIN (nobody reads, buffer full) or EIO: dropped, as on a wire */
        }
        off += (size_t)n;
    }
    txlen = 0;
}

static void uart_out(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    (void)param;
    if (txlen == sizeof(txbuf))
        flush_tx();
    txbuf[txlen++] = (uint8_t)value;
    if (trace_uart)
        printf("T %llu %02x\n", (unsigned long long)avr->cycle, value & 0xFF);
}

static void feed_uart(void);

/* The UART has room again (simavr signals it when its input fifo runs empty): refill it at
 * once, so the line never idles while the host has bytes waiting. */
static void uart_xon(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    (void)value;
    (void)param;
    xoff = 0;
    feed_uart();
}

static void uart_xoff(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    (void)value;
    (void)param;
    xoff = 1;
}

static void pin_change(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    struct rc_pin *p = param;
    if (value) {
        p->rise = avr->cycle;
        return;
    }
    if (!p->rise)
        return;
    int64_t w = (int64_t)(avr->cycle - p->rise);
    p->rise = 0;
    if (p->reported < 0 || tolerance <= 0 || llabs(w - p->reported) > tolerance) {
        p->reported = w;
        printf("P %llu %d %lld\n", (unsigned long long)avr->cycle, p->arduino_pin, (long long)w);
    }
}

static void on_signal(int sig)
{
    (void)sig;
    quit = 1;
}

static double wall_now(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + ts.tv_nsec * 1e-9;
}

static void read_pty(void)
{
    if (rxhead && rxhead == rxlen)
        rxhead = rxlen = 0;
    if (rxhead > sizeof(rxbuf) / 2) {
        memmove(rxbuf, rxbuf + rxhead, rxlen - rxhead);
        rxlen -= rxhead;
        rxhead = 0;
    }
    if (rxlen == sizeof(rxbuf))
        return; /* back-pressure: the host's writes wait in the pty */
    ssize_t n = read(pty_fd, rxbuf + rxlen, sizeof(rxbuf) - rxlen);
    if (n > 0)
        rxlen += (size_t)n;
}

static void feed_uart(void)
{
    static int busy = 0; /* raising the input may signal XON again: no recursion */
    if (busy || !uart_input)
        return;
    busy = 1;
    while (!xoff && rxhead < rxlen) {
        uint8_t b = rxbuf[rxhead++];
        if (trace_uart)
            printf("R %llu %02x\n", (unsigned long long)avr->cycle, b);
        avr_raise_irq(uart_input, b);
    }
    busy = 0;
}

static int open_own_pty(void)
{
    int fd = posix_openpt(O_RDWR | O_NOCTTY);
    if (fd < 0 || grantpt(fd) || unlockpt(fd))
        return -1;
    const char *name = ptsname(fd);
    if (!name)
        return -1;
    int s = open(name, O_RDWR | O_NOCTTY); /* raw mode, kept open so reads never see EIO */
    if (s >= 0) {
        struct termios t;
        if (tcgetattr(s, &t) == 0) {
            cfmakeraw(&t);
            tcsetattr(s, TCSANOW, &t);
        }
    }
    printf("PTY %s\n", name);
    return fd;
}

int main(int argc, char **argv)
{
    const char *elf = NULL;
    double speed = 1.0, clock_ms = 10.0, max_ms = 0.0;
    for (int i = 1; i < argc; i++) {
        if (!strcmp(argv[i], "--fd") && i + 1 < argc)
            pty_fd = atoi(argv[++i]);
        else if (!strcmp(argv[i], "--speed") && i + 1 < argc)
            speed = atof(argv[++i]);
        else if (!strcmp(argv[i], "--tolerance") && i + 1 < argc)
            tolerance = atoll(argv[++i]);
        else if (!strcmp(argv[i], "--clock-ms") && i + 1 < argc)
            clock_ms = atof(argv[++i]);
        else if (!strcmp(argv[i], "--max-ms") && i + 1 < argc)
            max_ms = atof(argv[++i]);
        else if (!strcmp(argv[i], "--trace-uart"))
            trace_uart = 1;
        else if (argv[i][0] != '-' && !elf)
            elf = argv[i];
        else {
            fprintf(stderr, "usage: %s [--fd N] [--speed S] [--trace-uart] [--tolerance CYC] "
                            "[--clock-ms MS] [--max-ms MS] firmware.elf\n", argv[0]);
            return 2;
        }
    }
    if (!elf) {
        fprintf(stderr, "simavr_harness: no firmware given\n");
        return 2;
    }
    setvbuf(stdout, NULL, _IOFBF, 1 << 16);

    elf_firmware_t fw;
    memset(&fw, 0, sizeof(fw));
    if (elf_read_firmware(elf, &fw)) {
        fprintf(stderr, "simavr_harness: cannot read %s\n", elf);
        return 2;
    }
    avr = avr_make_mcu_by_name("atmega2560");
    if (!avr) {
        fprintf(stderr, "simavr_harness: simavr has no atmega2560\n");
        return 2;
    }
    avr_init(avr);
    avr->frequency = F_CPU;
    avr->log = LOG_ERROR;
    avr_load_firmware(avr, &fw);
    avr->frequency = F_CPU; /* the ELF has no .mmcu section: ours wins */

    if (pty_fd < 0 && (pty_fd = open_own_pty()) < 0) {
        fprintf(stderr, "simavr_harness: cannot open a pty: %s\n", strerror(errno));
        return 2;
    }
    fcntl(pty_fd, F_SETFL, fcntl(pty_fd, F_GETFL) | O_NONBLOCK);

    /* Pin 3 (PE5) is also INT5. With its ISC bits at their reset value (low level) simavr's
     * "strict" level mode polls the pin every cycle while it is low, INT5 enabled or not,
     * which is most of the time for an RC pulse, and slows the simulation several-fold.
     * The firmware enables no external interrupt, so nothing the firmware sees changes. */
    for (uint8_t i = 0; i < 8; i++)
        avr_extint_set_strict_lvl_trig(avr, i, 0);

    /* UART0: no console printing, no host sleeps while the firmware polls */
    uint32_t flags = 0;
    avr_ioctl(avr, AVR_IOCTL_UART_GET_FLAGS('0'), &flags);
    flags &= ~(AVR_UART_FLAG_STDIO | AVR_UART_FLAG_POLL_SLEEP);
    avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags);
    uart_input = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT),
                            uart_out, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XON),
                            uart_xon, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XOFF),
                            uart_xoff, NULL);
    for (size_t i = 0; i < NPINS; i++)
        avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ(pins[i].port),
                                              pins[i].bit),
                                pin_change, &pins[i]);

    signal(SIGTERM, on_signal);
    signal(SIGINT, on_signal);
    signal(SIGPIPE, SIG_IGN);
    printf("H %lu atmega2560\n", F_CPU);
    fflush(stdout);

    const uint64_t slice = F_CPU / 1000;                 /* 1 ms of MCU time */
    const uint64_t clock_every = (uint64_t)(clock_ms * F_CPU / 1000.0);
    const uint64_t max_cycles = (uint64_t)(max_ms * F_CPU / 1000.0);
    uint64_t next_clock = 0;
    double wall0 = wall_now();
    uint64_t cycle0 = avr->cycle;
    int rc = 0;

    while (!quit) {
        uint64_t end = avr->cycle + slice;
        int state = cpu_Running;
        while (avr->cycle < end) {
            state = avr_run(avr);
            if (state == cpu_Done || state == cpu_Crashed)
                break;
        }
        if (state == cpu_Done || state == cpu_Crashed) {
            printf("X %llu %s\n", (unsigned long long)avr->cycle,
                   state == cpu_Done ? "done" : "crashed");
            rc = 3;
            break;
        }
        flush_tx();
        read_pty();
        feed_uart();
        if (clock_every && avr->cycle >= next_clock) {
            printf("C %llu\n", (unsigned long long)avr->cycle);
            next_clock = avr->cycle + clock_every;
        }
        fflush(stdout);
        if (max_cycles && avr->cycle >= max_cycles)
            break;
        if (speed > 0) {
            /* never ahead of the wall clock; a lag of more than 50 ms is forgiven, not
             * caught up in a burst (the host would see the board race) */
            double mcu = (double)(avr->cycle - cycle0) / F_CPU / speed;
            double ahead = mcu - (wall_now() - wall0);
            if (ahead < -0.05) {
                wall0 = wall_now() - mcu;
            } else if (ahead > 0) {
                /* at most one slice ahead: input waits at most 1 ms */
                struct timespec ts = {0, (long)(ahead * 1e9)};
                nanosleep(&ts, NULL);
            }
        }
    }
    flush_tx();
    fflush(stdout);
    return rc;
}

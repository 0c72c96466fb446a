/* simavr host for the servo board: runs the REAL firmware .elf on a simulated ATmega328P.
 *
 * usage: servo_simavr_host FIRMWARE.elf
 *   UART0 <-> a pseudo-terminal (own bridge honouring the UART's XON/XOFF, not uart_pty);
 *   servo pulse width measured on PB1 (D9) from pin edges timestamped with the cycle counter;
 *   length-sensor voltage injected into ADC0; simulated time paced to the wall clock.
 * Line protocol with the mechanics model (stdin -> host, stdout -> model):
 *   in  "A <mV>"      set ADC0 to <mV> millivolts (AVCC = 5000 mV)
 *   in  "Q"           quit
 *   out "P <path>"    the UART's pty slave is ready at <path>;  "X": the pty went away (exit)
 *   out "S <sim_us> <pulse_ns>"  every 1 ms of simulated time: last pulse width (0: none for 100 ms)
 * simavr's own console output is redirected to stderr. Exits on stdin EOF, on SIGTERM/SIGINT and
 * when its parent process dies. */
#define _GNU_SOURCE
#include <errno.h>
#include <fcntl.h>
#include <poll.h>
#include <pty.h>
#include <signal.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include "avr_adc.h"
#include "avr_ioport.h"
#include "avr_uart.h"
#include "sim_avr.h"
#include "sim_elf.h"
#include "sim_time.h"

#define IO_PERIOD_NS 200000ull      /* service fds every 0.2 ms of simulated time */
#define MAX_LAG_NS 20000000ll       /* if we fall further behind the wall clock, slip */
#define NO_PULSE_NS 100000000ull    /* no edge for 100 ms: report "no pulse" */

static volatile sig_atomic_t stop_requested;

static struct {
    avr_t *avr;
    int master, slave, out_fd;
    uint8_t to_pty[8192];
    size_t to_pty_len;
    uint8_t from_pty[256];
    size_t from_len, from_pos;
    int xoff;
    avr_irq_t *uart_in, *adc0;
    avr_cycle_count_t rise_cycle, last_fall_cycle;
    uint32_t pulse_ns;
    int pin_high;
    char ev[65536];
    size_t ev_len;
    char cmd[256];
    size_t cmd_len;
    unsigned long dropped_tx, dropped_events, slips;
} g = {.master = -1, .slave = -1};

static uint64_t now_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (uint64_t)ts.tv_sec * 1000000000ull + (uint64_t)ts.tv_nsec;
}

static void emit(const char *fmt, ...)
{
    char line[160];
    va_list ap;
    va_start(ap, fmt);
    int n = vsnprintf(line, sizeof line, fmt, ap);
    va_end(ap);
    if (n <= 0 || (size_t)n >= sizeof line || g.ev_len + (size_t)n > sizeof g.ev) {
        g.dropped_events++;
        return;
    }
    memcpy(g.ev + g.ev_len, line, (size_t)n);
    g.ev_len += (size_t)n;
}

static void pty_open(void)
{
    int m, s;
    char path[128];
    struct termios t;
    if (openpty(&m, &s, NULL, NULL, NULL) < 0) {
        perror("openpty");
        stop_requested = 1;
        return;
    }
    tcgetattr(s, &t);
    cfmakeraw(&t);
    tcsetattr(s, TCSANOW, &t);
    fcntl(m, F_SETFL, fcntl(m, F_GETFL) | O_NONBLOCK);
    fcntl(m, F_SETFD, FD_CLOEXEC);
    fcntl(s, F_SETFD, FD_CLOEXEC);
    if (ttyname_r(s, path, sizeof path) != 0)
        snprintf(path, sizeof path, "?");
    g.master = m;
    g.slave = s; /* kept open so that the master never sees a hang-up between clients */
    emit("P %s\n", path);
}

static void pty_close(void)
{
    if (g.master < 0)
        return;
    close(g.master);
    close(g.slave);
    g.master = g.slave = -1;
    g.to_pty_len = g.from_len = g.from_pos = 0;
    emit("X\n");
}

/* --- simavr callbacks --------------------------------------------------------------------- */
static void uart_out_cb(avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq, (void)param;
    if (g.master < 0)
        return;
    if (g.to_pty_len < sizeof g.to_pty)
        g.to_pty[g.to_pty_len++] = (uint8_t)value;
    else
        g.dropped_tx++;
}

static void xon_cb(avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq, (void)param;
    if (value)
        g.xoff = 0;
}

static void xoff_cb(avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq, (void)param;
    g.xoff = value != 0;
}

static void pin_cb(avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq, (void)param;
    int high = value != 0;
    if (high && !g.pin_high) {
        g.rise_cycle = g.avr->cycle;
    } else if (!high && g.pin_high) {
        g.pulse_ns = (uint32_t)avr_cycles_to_nsec(g.avr, g.avr->cycle - g.rise_cycle);
        g.last_fall_cycle = g.avr->cycle;
    }
    g.pin_high = high;
}

static avr_cycle_count_t sample_cb(avr_t *avr, avr_cycle_count_t when, void *param)
{
    (void)param;
    uint64_t sim_ns = avr_cycles_to_nsec(avr, avr->cycle);
    int fresh = g.last_fall_cycle && avr_cycles_to_nsec(avr, avr->cycle - g.last_fall_cycle) < NO_PULSE_NS;
    emit("S %llu %u\n", (unsigned long long)(sim_ns / 1000u), fresh ? g.pulse_ns : 0u);
    return when + avr_usec_to_cycles(avr, 1000);
}

static void no_sleep(avr_t *avr, avr_cycle_count_t how_long)
{
    (void)avr, (void)how_long; /* pacing is done against the wall clock in main() */
}

/* --- I/O ---------------------------------------------------------------------------------- */
static void handle_command(char *line)
{
    unsigned long v;
    if (sscanf(line, "A %lu", &v) == 1) {
        avr_raise_irq(g.adc0, (uint32_t)v);
    } else if (line[0] == 'Q') {
        stop_requested = 1;
    } else if (line[0]) {
        fprintf(stderr, "servo_simavr_host: unknown command '%s'\n", line);
    }
}

static void read_commands(void)
{
    for (;;) {
        ssize_t n = read(STDIN_FILENO, g.cmd + g.cmd_len, sizeof g.cmd - 1 - g.cmd_len);
        if (n == 0) { /* parent closed the pipe */
            stop_requested = 1;
            return;
        }
        if (n < 0) {
            if (errno != EAGAIN && errno != EINTR)
                stop_requested = 1;
            return;
        }
        g.cmd_len += (size_t)n;
        char *start = g.cmd, *nl;
        while ((nl = memchr(start, '\n', g.cmd_len - (size_t)(start - g.cmd))) != NULL) {
            *nl = 0;
            handle_command(start);
            start = nl + 1;
        }
        g.cmd_len -= (size_t)(start - g.cmd);
        memmove(g.cmd, start, g.cmd_len);
        if (g.cmd_len == sizeof g.cmd - 1) /* overlong line: drop it */
            g.cmd_len = 0;
    }
}

static void feed_uart(void)
{
    while (!g.xoff && g.from_pos < g.from_len)
        avr_raise_irq(g.uart_in, g.from_pty[g.from_pos++]);
    if (g.from_pos == g.from_len)
        g.from_pos = g.from_len = 0;
}

static void service_io(int64_t timeout_ns)
{
    struct pollfd fds[3];
    int nfds = 0, i_pty = -1, i_out = -1;
    fds[nfds++] = (struct pollfd){.fd = STDIN_FILENO, .events = POLLIN};
    if (g.master >= 0) {
        short ev = (short)((g.from_len == 0 ? POLLIN : 0) | (g.to_pty_len ? POLLOUT : 0));
        i_pty = nfds;
        fds[nfds++] = (struct pollfd){.fd = g.master, .events = ev};
    }
    if (g.ev_len) {
        i_out = nfds;
        fds[nfds++] = (struct pollfd){.fd = g.out_fd, .events = POLLOUT};
    }
    if (timeout_ns > 5000000)
        timeout_ns = 5000000;
    struct timespec ts = {.tv_sec = 0, .tv_nsec = timeout_ns > 0 ? timeout_ns : 0};
    if (ppoll(fds, (nfds_t)nfds, &ts, NULL) < 0)
        return;
    if (fds[0].revents & (POLLIN | POLLHUP | POLLERR))
        read_commands();
    if (i_pty >= 0 && (fds[i_pty].revents & POLLIN)) {
        ssize_t n = read(g.master, g.from_pty, sizeof g.from_pty);
        if (n > 0) {
            g.from_len = (size_t)n;
            g.from_pos = 0;
        }
    }
    if (i_pty >= 0 && (fds[i_pty].revents & POLLOUT) && g.master >= 0) {
        ssize_t n = write(g.master, g.to_pty, g.to_pty_len);
        if (n > 0) {
            g.to_pty_len -= (size_t)n;
            memmove(g.to_pty, g.to_pty + n, g.to_pty_len);
        }
    }
    if (i_out >= 0 && (fds[i_out].revents & (POLLOUT | POLLERR | POLLHUP))) {
        ssize_t n = write(g.out_fd, g.ev, g.ev_len);
        if (n > 0) {
            g.ev_len -= (size_t)n;
            memmove(g.ev, g.ev + n, g.ev_len);
        } else if (n < 0 && errno == EPIPE) {
            stop_requested = 1;
        }
    }
    feed_uart();
}

static void on_signal(int sig)
{
    (void)sig;
    stop_requested = 1;
}

int main(int argc, char **argv)
{
    if (argc != 2) {
        fprintf(stderr, "usage: %s FIRMWARE.elf\n", argv[0]);
        return 2;
    }
    pid_t parent = getppid();
    g.out_fd = dup(STDOUT_FILENO); /* our event channel; simavr's printf goes to stderr */
    dup2(STDERR_FILENO, STDOUT_FILENO);
    fcntl(g.out_fd, F_SETFL, fcntl(g.out_fd, F_GETFL) | O_NONBLOCK);
    fcntl(STDIN_FILENO, F_SETFL, fcntl(STDIN_FILENO, F_GETFL) | O_NONBLOCK);
    signal(SIGPIPE, SIG_IGN);
    struct sigaction sa = {.sa_handler = on_signal};
    sigaction(SIGTERM, &sa, NULL);
    sigaction(SIGINT, &sa, NULL);

    elf_firmware_t fw;
    memset(&fw, 0, sizeof fw);
    if (elf_read_firmware(argv[1], &fw) != 0) {
        fprintf(stderr, "servo_simavr_host: cannot read %s\n", argv[1]);
        return 1;
    }
    avr_t *avr = avr_make_mcu_by_name("atmega328p");
    if (!avr)
        return 1;
    avr_init(avr);
    avr_load_firmware(avr, &fw);
    avr->frequency = 16000000;
    avr->vcc = avr->avcc = avr->aref = 5000;
    avr->sleep = no_sleep;
    g.avr = avr;

    uint32_t flags = 0;
    avr_ioctl(avr, AVR_IOCTL_UART_GET_FLAGS('0'), &flags);
    flags &= ~(uint32_t)(AVR_UART_FLAG_STDIO | AVR_UART_FLAG_POLL_SLEEP);
    avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags);
    g.uart_in = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT), uart_out_cb, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XON), xon_cb, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XOFF), xoff_cb, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('B'), 1), pin_cb, NULL);
    g.adc0 = avr_io_getirq(avr, AVR_IOCTL_ADC_GETIRQ, ADC_IRQ_ADC0);
    avr_raise_irq(g.adc0, 4500); /* L size until the model speaks */
    avr_cycle_timer_register_usec(avr, 1000, sample_cb, NULL);

    pty_open();
    /* Pacing: "ahead" = simulated time - wall time since t0 (signed). When the host was not
     * scheduled for a while (a loaded machine), move the anchor t0 FORWARD so the lag is cut to
     * MAX_LAG_NS: simulated time then resumes at 1x instead of sprinting to catch up. */
    int64_t t0 = (int64_t)now_ns();
    uint64_t next_io_ns = 0;
    int state = cpu_Running;
    while (!stop_requested) {
        for (int i = 0; i < 256 && state != cpu_Done && state != cpu_Crashed; i++)
            state = avr_run(avr);
        if (state == cpu_Done || state == cpu_Crashed) {
            fprintf(stderr, "servo_simavr_host: firmware stopped (state %d)\n", state);
            break;
        }
        uint64_t sim_ns = avr_cycles_to_nsec(avr, avr->cycle);
        if (sim_ns < next_io_ns)
            continue;
        next_io_ns = sim_ns + IO_PERIOD_NS;
        int64_t ahead = (int64_t)sim_ns - ((int64_t)now_ns() - t0);
        if (ahead < -MAX_LAG_NS) { /* overloaded host: slip instead of racing to catch up */
            t0 += -ahead - MAX_LAG_NS; /* now ahead == -MAX_LAG_NS */
            g.slips++;
        }
        do {
            service_io(ahead);
            ahead = (int64_t)sim_ns - ((int64_t)now_ns() - t0);
        } while (ahead > 0 && !stop_requested);
        if (getppid() != parent)
            break;
    }
    pty_close();
    fprintf(stderr, "servo_simavr_host: exit (tx dropped %lu, events dropped %lu, slips %lu)\n",
            g.dropped_tx, g.dropped_events, g.slips);
    return 0;
}

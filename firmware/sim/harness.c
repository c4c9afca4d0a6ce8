/* harness: run the leg firmware in simavr with its UART on a pseudo-terminal, and report every
 * servo pulse it produces as JSON lines. See firmware/README.md for the command line and the
 * lines it writes. With --imu ADDR an MPU-6050 model answers on the TWI (see "MPU-6050" below),
 * fed from stdin.
 *
 * One thread: simulate a slice (1 ms of simulated time), move bytes between the pty and the
 * simulated UART, and, unless --fast, sleep until the wall clock has caught up (waking early
 * when the host writes). The pty is read while it is written, so neither direction can
 * deadlock; bytes go into the UART only while simavr signals XON (its 64-byte input FIFO has
 * room), and the rest wait here or in the pty, which then pushes back on the writer.
 *
 * With --lockstep the host owns the clock: simulated time runs only up to the bound of the last
 * "run T_MS" line on stdin, as fast as it can, and then stands still (the pty still moving
 * bytes) after an "at" line says it got there. A host stepping another simulation (the physics
 * world) this way keeps both on one clock. */
#include <errno.h>
#include <fcntl.h>
#include <getopt.h>
#include <math.h>
#include <poll.h>
#include <pty.h>
#include <signal.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/prctl.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include "avr_extint.h"
#include "avr_ioport.h"
#include "avr_twi.h"
#include "avr_uart.h"
#include "sim_avr.h"
#include "sim_cycle_timers.h"
#include "sim_elf.h"
#include "sim_gdb.h"
#include "sim_irq.h"

#define MAX_PINS 8
#define FRAME_MS 20.0

typedef struct pin_watch {
    struct harness *h;
    int arduino_pin;
    int high;
    int pulsing;             /* a pulse was seen and no "stopped" reported since */
    avr_cycle_count_t rise, last_rise, last_emit;
    double last_us;          /* -1 before the first emitted pulse */
} pin_watch;

typedef struct byte_queue {
    uint8_t *buf;
    size_t size, head, len;  /* ring */
} byte_queue;

/* An MPU-6050 on the TWI bus: the registers the driver uses, its data fed from stdin. */
typedef struct mpu6050 {
    struct harness *h;
    avr_irq_t *irq;          /* ours: [TWI_IRQ_INPUT] we raise to the MCU, [TWI_IRQ_OUTPUT] it raises to us */
    int addr;                /* 7-bit; 0: no chip on the bus */
    int present;             /* 0: acknowledges nothing, as an unplugged chip */
    int selected, index, reading;
    uint8_t ptr;
    uint8_t reg[128];
    double accel[3], gyro[3]; /* m/s^2, rad/s in the chip's axes */
    double temp_c;
} mpu6050;

typedef struct harness {
    avr_t *avr;
    FILE *out;
    int changes_only, fast, cpu_load, rx_events;
    int lockstep, at_said;      /* --lockstep: run only up to `until`; "at" said for it */
    avr_cycle_count_t heartbeat_cycles, stop_after, hang_at, until;
    pin_watch pins[MAX_PINS];
    int n_pins;
    /* UART <-> pty */
    int master, slave;
    avr_irq_t *uart_in;
    int xoff;
    byte_queue to_mcu, from_mcu;
    avr_uart_t *uart;           /* for the input FIFO's read cursor: when the firmware takes a byte */
    unsigned fifo_read;
    uint8_t in_flight[64];      /* the bytes in simavr's FIFO, in order, with their entry cycles */
    avr_cycle_count_t in_flight_at[64];
    unsigned in_flight_head, in_flight_len;
    size_t dropped_out;
    mpu6050 imu;
    char cmd[256];              /* stdin: the line being read */
    size_t cmd_len;
    int stdin_open;
    /* CPU load, and the deepest the stack went */
    avr_cycle_count_t window_start, isr_cycles;
    uint16_t min_sp;
} harness;

static volatile sig_atomic_t stop_signal;

static void on_signal(int sig) { stop_signal = sig; }

static double cycles_ms(const harness *h, avr_cycle_count_t c)
{
    return (double)c * 1000.0 / (double)h->avr->frequency;
}

static void die(const char *msg)
{
    fprintf(stderr, "harness: %s\n", msg);
    exit(2);
}

static void q_init(byte_queue *q, size_t size)
{
    q->buf = malloc(size);
    if (!q->buf)
        die("out of memory");
    q->size = size;
    q->head = q->len = 0;
}

static int q_push(byte_queue *q, uint8_t b)
{
    if (q->len == q->size)
        return 0;
    q->buf[(q->head + q->len++) % q->size] = b;
    return 1;
}

/* ---- pulses ------------------------------------------------------------------------------- */
static void emit_pulse(harness *h, pin_watch *p, double us)
{
    fprintf(h->out, "{\"pin\": %d, \"pulse_us\": %.4f, \"t_ms\": %.4f}\n", p->arduino_pin, us,
            cycles_ms(h, p->rise));
    p->last_us = us;
    p->last_emit = p->rise;
}

static void on_pin(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    pin_watch *p = param;
    harness *h = p->h;
    int level = value != 0;
    if (level == p->high)
        return;
    p->high = level;
    avr_cycle_count_t now = h->avr->cycle;
    if (level) {
        p->rise = now;
        return;
    }
    if (!p->rise)
        return; /* a fall with no rise seen: the pin started high */
    double us = (double)(now - p->rise) * 1e6 / (double)h->avr->frequency;
    p->pulsing = 1;
    p->last_rise = p->rise;
    if (!h->changes_only || p->last_us < 0 || fabs(us - p->last_us) >= 0.1 ||
        p->rise - p->last_emit >= h->heartbeat_cycles)
        emit_pulse(h, p, us);
}

/* a pin that pulsed and then had no rising edge for three frames has stopped */
static void check_stopped(harness *h)
{
    avr_cycle_count_t limit = (avr_cycle_count_t)(3 * FRAME_MS * h->avr->frequency / 1000.0);
    for (int i = 0; i < h->n_pins; i++) {
        pin_watch *p = &h->pins[i];
        if (p->pulsing && !p->high && h->avr->cycle - p->last_rise > limit) {
            fprintf(h->out, "{\"pin\": %d, \"event\": \"stopped\", \"t_ms\": %.4f}\n", p->arduino_pin,
                    cycles_ms(h, h->avr->cycle));
            p->pulsing = 0;
            p->last_us = -1;
        }
    }
}

static int port_of(int arduino_pin, char *port, int *bit)
{
    if (arduino_pin >= 0 && arduino_pin <= 7)
        *port = 'D', *bit = arduino_pin;
    else if (arduino_pin >= 8 && arduino_pin <= 13)
        *port = 'B', *bit = arduino_pin - 8;
    else if (arduino_pin >= 14 && arduino_pin <= 19)
        *port = 'C', *bit = arduino_pin - 14;
    else
        return 0;
    return 1;
}

/* ---- UART --------------------------------------------------------------------------------- */
static void on_uart_out(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    harness *h = param;
    if (!q_push(&h->from_mcu, (uint8_t)value))
        h->dropped_out++;
}

static void on_xon(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq, (void)value;
    ((harness *)param)->xoff = 0;
}

static void on_xoff(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq, (void)value;
    ((harness *)param)->xoff = 1;
}

static avr_uart_t *find_uart(avr_t *avr)
{
    for (avr_io_t *io = avr->io_port; io; io = io->next)
        if (io->kind && !strcmp(io->kind, "uart") && ((avr_uart_t *)io)->name == '0')
            return (avr_uart_t *)io;
    return NULL;
}

static void feed_uart(harness *h)
{
    while (!h->xoff && h->to_mcu.len && h->in_flight_len < 64) {
        uint8_t b = h->to_mcu.buf[h->to_mcu.head];
        h->to_mcu.head = (h->to_mcu.head + 1) % h->to_mcu.size;
        h->to_mcu.len--;
        unsigned slot = (h->in_flight_head + h->in_flight_len++) % 64;
        h->in_flight[slot] = b;
        h->in_flight_at[slot] = h->avr->cycle;
        avr_raise_irq(h->uart_in, b);
    }
}

/* the firmware read UDR: the byte at the head of the FIFO has been delivered */
static void track_delivery(harness *h)
{
    unsigned r = h->uart->input.read;
    while (h->fifo_read != r && h->in_flight_len) {
        h->fifo_read = (h->fifo_read + 1) % uart_fifo_fifo_size;
        unsigned slot = h->in_flight_head;
        h->in_flight_head = (h->in_flight_head + 1) % 64;
        h->in_flight_len--;
        if (h->in_flight[slot] == 0 && h->rx_events)
            fprintf(h->out, "{\"event\": \"rx_frame\", \"t_ms\": %.4f, \"t_in_ms\": %.4f}\n",
                    cycles_ms(h, h->avr->cycle), cycles_ms(h, h->in_flight_at[slot]));
    }
    h->fifo_read = r;
}

static void pump_pty(harness *h)
{
    uint8_t buf[512];
    while (h->to_mcu.len < h->to_mcu.size) {
        size_t room = h->to_mcu.size - h->to_mcu.len;
        ssize_t n = read(h->master, buf, room < sizeof buf ? room : sizeof buf);
        if (n <= 0)
            break; /* EAGAIN: nothing written; EIO cannot happen while we hold the slave */
        for (ssize_t i = 0; i < n; i++)
            q_push(&h->to_mcu, buf[i]);
    }
    while (h->from_mcu.len) {
        byte_queue *q = &h->from_mcu;
        size_t run = q->size - q->head < q->len ? q->size - q->head : q->len;
        ssize_t n = write(h->master, q->buf + q->head, run);
        if (n <= 0)
            break; /* the pty is full: nobody reads it; keep the bytes */
        q->head = (q->head + (size_t)n) % q->size;
        q->len -= (size_t)n;
    }
}

static void open_pty(harness *h)
{
    char name[128];
    struct termios t;
    if (openpty(&h->master, &h->slave, name, NULL, NULL) < 0)
        die("openpty failed");
    /* raw, so the line discipline neither echoes nor rewrites bytes before a client sets it */
    tcgetattr(h->slave, &t);
    cfmakeraw(&t);
    tcsetattr(h->slave, TCSANOW, &t);
    fcntl(h->master, F_SETFL, fcntl(h->master, F_GETFL) | O_NONBLOCK);
    printf("{\"pty\": \"%s\"}\n", name);
    fflush(stdout);
}

/* ---- MPU-6050 -----------------------------------------------------------------------------
 * The registers the driver uses: WHO_AM_I 0x75 reads 0x68; PWR_MGMT_1 0x6B is 0x40 (asleep) at
 * power-up, and asleep the data registers keep their last values (0 at first); SMPLRT_DIV 0x19,
 * CONFIG 0x1A, GYRO_CONFIG 0x1B and ACCEL_CONFIG 0x1C are kept, and the last two scale the data:
 * ACCEL_XOUT_H 0x3B .. GYRO_ZOUT_L 0x48, big-endian, taken when a read begins (the chip's burst
 * read gives one sample). A write sets the register pointer, then registers from it on; a read
 * goes on from the pointer. Each write of a register and each read of the data registers is a
 * line (imu_write, imu_read). */
#define MPU_G 9.80665
#define MPU_PI 3.14159265358979323846

static int16_t mpu_counts(double v)
{
    v = v < 0 ? v - 0.5 : v + 0.5;
    return v > 32767 ? 32767 : v < -32768 ? -32768 : (int16_t)v;
}

static void mpu_latch(mpu6050 *m)
{
    if (m->reg[0x6B] & 0x40)
        return; /* asleep */
    double per_g = 16384.0 / (1 << ((m->reg[0x1C] >> 3) & 3));
    double per_dps = 131.0 / (1 << ((m->reg[0x1B] >> 3) & 3));
    int16_t v[7];
    for (int k = 0; k < 3; k++) {
        v[k] = mpu_counts(m->accel[k] / MPU_G * per_g);
        v[4 + k] = mpu_counts(m->gyro[k] * 180.0 / MPU_PI * per_dps);
    }
    v[3] = mpu_counts((m->temp_c - 36.53) * 340.0);
    for (int k = 0; k < 7; k++) {
        m->reg[0x3B + 2 * k] = (uint8_t)((uint16_t)v[k] >> 8);
        m->reg[0x3C + 2 * k] = (uint8_t)v[k];
    }
}

static void mpu_reply(mpu6050 *m, uint8_t msg, uint8_t data)
{
    avr_raise_irq(m->irq + TWI_IRQ_INPUT, avr_twi_irq_msg(msg, (uint8_t)(m->addr << 1), data));
}

static void mpu_on_twi(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    mpu6050 *m = param;
    harness *h = m->h;
    avr_twi_msg_irq_t v;
    v.u.v = value;
    if (v.u.twi.msg & TWI_COND_STOP)
        m->selected = 0;
    if (v.u.twi.msg & TWI_COND_START) {
        m->selected = m->present && (v.u.twi.addr >> 1) == m->addr;
        m->index = 0;
        m->reading = v.u.twi.addr & 1;
        if (m->selected) {
            mpu_reply(m, TWI_COND_ACK, 1);
            if (m->reading && m->ptr >= 0x3B && m->ptr <= 0x48) {
                mpu_latch(m);
                fprintf(h->out, "{\"event\": \"imu_read\", \"t_ms\": %.4f, \"awake\": %d}\n",
                        cycles_ms(h, h->avr->cycle), !(m->reg[0x6B] & 0x40));
            }
        }
        return;
    }
    if (!m->selected)
        return;
    if (v.u.twi.msg & TWI_COND_WRITE) {
        mpu_reply(m, TWI_COND_ACK, 1);
        if (m->index++ == 0) {
            m->ptr = v.u.twi.data & 0x7F;
        } else {
            uint8_t r = m->ptr++ & 0x7F;
            if ((r >= 0x19 && r <= 0x1C) || r == 0x6B)
                m->reg[r] = v.u.twi.data;
            fprintf(h->out, "{\"event\": \"imu_write\", \"t_ms\": %.4f, \"reg\": %d, \"value\": %d}\n",
                    cycles_ms(h, h->avr->cycle), r, v.u.twi.data);
        }
    }
    if (v.u.twi.msg & TWI_COND_READ) {
        uint8_t r = m->ptr++ & 0x7F;
        mpu_reply(m, TWI_COND_READ, m->reg[r]);
    }
}

static void mpu_reset(mpu6050 *m)
{
    memset(m->reg, 0, sizeof m->reg);
    m->reg[0x6B] = 0x40;
    m->reg[0x75] = 0x68;
    m->selected = 0;
    m->ptr = 0;
}

static void mpu_attach(harness *h, int addr)
{
    static const char *names[TWI_IRQ_COUNT] = {[TWI_IRQ_INPUT] = "8>mpu6050.out", [TWI_IRQ_OUTPUT] = "32<mpu6050.in",
                                               [TWI_IRQ_STATUS] = "8<mpu6050.status"};
    mpu6050 *m = &h->imu;
    m->h = h;
    m->addr = addr;
    m->present = 1;
    m->accel[2] = MPU_G; /* lying flat, at rest */
    m->temp_c = 25.0;
    mpu_reset(m);
    m->irq = avr_alloc_irq(&h->avr->irq_pool, 0, TWI_IRQ_COUNT, names);
    avr_irq_register_notify(m->irq + TWI_IRQ_OUTPUT, mpu_on_twi, m);
    avr_connect_irq(m->irq + TWI_IRQ_INPUT, avr_io_getirq(h->avr, AVR_IOCTL_TWI_GETIRQ(0), TWI_IRQ_INPUT));
    avr_connect_irq(avr_io_getirq(h->avr, AVR_IOCTL_TWI_GETIRQ(0), TWI_IRQ_OUTPUT), m->irq + TWI_IRQ_OUTPUT);
}

/* a line from stdin: "imu AX AY AZ GX GY GZ" (m/s^2, rad/s, the chip's axes), "imu counts AX AY
 * AZ GX GY GZ" (the same as the chip's counts at the firmware's ranges, +-4 g and +-500 deg/s:
 * 8192 per g, 65.5 per deg/s), "imu missing" (the chip stops answering, as unplugged; it powers
 * up asleep when it comes back), "imu present"; with --lockstep "run T_MS" (simulated time may
 * run up to T_MS) */
static void command_line(harness *h, char *line)
{
    mpu6050 *m = &h->imu;
    double v[6];
    if (h->lockstep && sscanf(line, "run %lf", &v[0]) == 1 && v[0] >= 0) {
        avr_cycle_count_t until = (avr_cycle_count_t)(v[0] * h->avr->frequency / 1000.0 + 0.5);
        if (until > h->until)
            h->until = until, h->at_said = 0;
        return;
    }
    if (!m->addr || strncmp(line, "imu ", 4))
        goto bad;
    if (sscanf(line + 4, "counts %lf %lf %lf %lf %lf %lf", &v[0], &v[1], &v[2], &v[3], &v[4], &v[5]) == 6) {
        /* back to SI, so that mpu_latch scales them by the ranges the firmware set (the same
         * counts again at +-4 g and +-500 deg/s: the round trip is far within half a count) */
        for (int k = 0; k < 3; k++)
            m->accel[k] = v[k] / 8192.0 * MPU_G, m->gyro[k] = v[3 + k] / 65.5 * MPU_PI / 180.0;
    } else if (!strcmp(line + 4, "missing")) {
        m->present = 0;
        m->selected = 0;
    } else if (!strcmp(line + 4, "present")) {
        if (!m->present)
            mpu_reset(m);
        m->present = 1;
    } else if (sscanf(line + 4, "%lf %lf %lf %lf %lf %lf", &v[0], &v[1], &v[2], &v[3], &v[4], &v[5]) == 6) {
        for (int k = 0; k < 3; k++)
            m->accel[k] = v[k], m->gyro[k] = v[3 + k];
    } else {
        goto bad;
    }
    return;
bad:
    fprintf(stderr, "harness: stdin: %s: expected \"imu AX AY AZ GX GY GZ\", \"imu counts AX AY AZ GX GY GZ\", "
            "\"imu missing\" or \"imu present\" (with --imu), or \"run T_MS\" (with --lockstep)\n", line);
}

static void pump_stdin(harness *h)
{
    char buf[512];
    while (h->stdin_open) {
        ssize_t n = read(STDIN_FILENO, buf, sizeof buf);
        if (n == 0)
            h->stdin_open = 0;
        if (n <= 0)
            return;
        for (ssize_t i = 0; i < n; i++) {
            if (buf[i] == '\n') {
                h->cmd[h->cmd_len] = 0;
                command_line(h, h->cmd);
                h->cmd_len = 0;
            } else if (h->cmd_len < sizeof h->cmd - 1) {
                h->cmd[h->cmd_len++] = buf[i];
            }
        }
    }
}

/* ---- fault injection ---------------------------------------------------------------------- */
/* --hang-at-ms: make the MCU hang as a firmware bug would, in a loop with interrupts off
 * (written to the last flash words), so that only the watchdog can end it. */
static void hang(harness *h)
{
    avr_t *avr = h->avr;
    uint32_t at = (avr->flashend - 3) & ~1u;
    /* nop; rjmp .-4 (a bare `rjmp .-2` with interrupts off is simavr's sign of a finished program) */
    avr->flash[at] = 0x00;
    avr->flash[at + 1] = 0x00;
    avr->flash[at + 2] = 0xFE;
    avr->flash[at + 3] = 0xCF;
    if (avr->codeend < avr->flashend)
        avr->codeend = avr->flashend;
    avr->sreg[S_I] = 0;
    avr->pc = at;
    avr->state = cpu_Running; /* it may have been asleep */
    fprintf(h->out, "{\"event\": \"hang\", \"t_ms\": %.4f}\n", cycles_ms(h, avr->cycle));
}

/* ---- main loop ---------------------------------------------------------------------------- */
static void no_sleep(avr_t *avr, avr_cycle_count_t how_long)
{
    (void)avr, (void)how_long; /* pacing is ours: see run() */
}

/* simavr's messages go to stderr, so that stdout holds JSON lines only; its chatter is dropped */
static void log_to_stderr(avr_t *avr, const int level, const char *format, va_list ap)
{
    (void)avr;
    if (level <= LOG_WARNING && level != LOG_OUTPUT) {
        fputs("simavr: ", stderr);
        vfprintf(stderr, format, ap);
    }
}

/* A cycle timer every slice: simavr skips a sleeping MCU's cycles up to its next timer, which
 * could be 4 ms away; this keeps every skip within one slice, so bytes from the host go in
 * at most one slice after they were written. */
static avr_cycle_count_t slice_tick(avr_t *avr, avr_cycle_count_t when, void *param)
{
    (void)avr, (void)param;
    return when + avr->frequency / 1000;
}

static double wall_s(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + ts.tv_nsec * 1e-9;
}

static int run(harness *h)
{
    avr_t *avr = h->avr;
    avr_cycle_count_t slice = avr->frequency / 1000; /* 1 ms, as slice_tick */
    avr_cycle_count_t window = (avr_cycle_count_t)(FRAME_MS * avr->frequency / 1000.0);
    double wall0 = wall_s();
    avr_cycle_count_t cycle0 = avr->cycle;
    int state = cpu_Running;
    while (!stop_signal) {
        if (h->lockstep && avr->cycle >= h->until) {
            if (!h->at_said) {
                fprintf(h->out, "{\"event\": \"at\", \"t_ms\": %.4f}\n", cycles_ms(h, avr->cycle));
                h->at_said = 1;
            }
            /* time stands still: move the pty's bytes and wait for the host's next bound */
            struct pollfd pfd[2] = {{.fd = h->master, .events = POLLIN}, {.fd = STDIN_FILENO, .events = POLLIN}};
            poll(pfd, 2, 100);
            pump_pty(h);
            pump_stdin(h);
            if (!h->stdin_open)
                break; /* the host has gone: nobody will move the clock again */
            continue;
        }
        avr_cycle_count_t end = avr->cycle + slice;
        if (h->lockstep && end > h->until)
            end = h->until;
        while (avr->cycle < end) {
            avr_cycle_count_t before = avr->cycle;
            int in_isr = avr->interrupts.running_ptr > 0;
            avr_flashaddr_t pc_before = avr->pc;
            state = avr_run(avr);
            if (avr->pc == 0 && pc_before != 0) { /* a reset: the watchdog's, or a jump to 0 */
                fprintf(h->out, "{\"event\": \"reset\", \"t_ms\": %.4f}\n", cycles_ms(h, avr->cycle));
                h->in_flight_len = 0; /* the UART's FIFO was emptied */
                h->fifo_read = h->uart->input.read;
                avr_cycle_timer_register(avr, slice, slice_tick, NULL); /* a reset clears them */
                /* the chip keeps its power through the MCU's reset: its registers stay */
            }
            if (in_isr || avr->interrupts.running_ptr > 0)
                h->isr_cycles += avr->cycle - before;
            if (h->uart->input.read != h->fifo_read)
                track_delivery(h);
            uint16_t sp = (uint16_t)(avr->data[0x5D] | (avr->data[0x5E] << 8)); /* SPL, SPH */
            if (sp < h->min_sp && sp > avr->ioend)
                h->min_sp = sp;
            if (state == cpu_Done || state == cpu_Crashed || state == cpu_Stopped)
                break; /* (stopped: gdb has it; time stands still) */
            if (h->cpu_load && avr->cycle - h->window_start >= window) {
                fprintf(h->out, "{\"event\": \"cpu\", \"t_ms\": %.4f, \"window_ms\": %.4f, "
                        "\"isr_cycles\": %llu, \"load\": %.6f}\n",
                        cycles_ms(h, avr->cycle), cycles_ms(h, avr->cycle - h->window_start),
                        (unsigned long long)h->isr_cycles,
                        (double)h->isr_cycles / (double)(avr->cycle - h->window_start));
                h->window_start = avr->cycle;
                h->isr_cycles = 0;
            }
        }
        if (state == cpu_Crashed) {
            fprintf(stderr, "harness: the firmware crashed at pc 0x%04x, t = %.3f ms\n", avr->pc,
                    cycles_ms(h, avr->cycle));
            return 3;
        }
        if (state == cpu_Done) {
            fprintf(stderr, "harness: the firmware stopped (sleep with interrupts off, or an "
                    "exit) at pc 0x%04x, t = %.3f ms\n", avr->pc, cycles_ms(h, avr->cycle));
            return 4;
        }
        pump_pty(h);
        feed_uart(h);
        pump_stdin(h);
        check_stopped(h);
        if (ferror(h->out)) {
            fprintf(stderr, "harness: cannot write the pulse lines: %s\n", strerror(errno));
            return 1;
        }
        if (h->stop_after && avr->cycle >= h->stop_after)
            break;
        if (h->hang_at && avr->cycle >= h->hang_at) {
            hang(h);
            h->hang_at = 0;
        }
        double ahead = (double)(avr->cycle - cycle0) / (double)avr->frequency - (wall_s() - wall0);
        if (h->lockstep)
            continue; /* the host paces */
        if (!h->fast && ahead > 0.001) {
            /* wait, but wake when the host writes, to take its bytes in at the right time */
            struct pollfd pfd = {.fd = h->master, .events = POLLIN};
            poll(&pfd, 1, (int)(ahead * 1000.0));
        }
        if (!h->fast && ahead < -0.2) { /* too slow for real time: do not try to catch up */
            wall0 = wall_s();
            cycle0 = avr->cycle;
        }
    }
    return 0;
}

static void usage(FILE *f)
{
    fprintf(f,
            "usage: harness [options] FIRMWARE.elf\n"
            "Runs the firmware (ATmega328P, 16 MHz) in simavr, its UART0 on a pseudo-terminal\n"
            "whose path is the first line on stdout ({\"pty\": \"/dev/pts/N\"}), and writes a JSON\n"
            "line per servo pulse: {\"pin\": 5, \"pulse_us\": 1500.0, \"t_ms\": 123.456}.\n"
            "  --pulses FILE       write the pulse and event lines to FILE, not stdout\n"
            "  --changes-only      a pulse line only when a pin's width changes by >= 0.1 us,\n"
            "                      and one per pin every --heartbeat-ms\n"
            "  --heartbeat-ms N    (default 1000)\n"
            "  --pins LIST         Arduino pins to watch (default 5,6,3)\n"
            "  --fast              do not pace simulated time to the wall clock\n"
            "  --duration-ms N     stop after N ms of simulated time\n"
            "  --cpu-load          a line per 20 ms of cycles spent in interrupt routines\n"
            "  --no-rx-events      no rx_frame lines\n"
            "  --mcu NAME --freq HZ   when the ELF does not say (default atmega328p, 16000000)\n"
            "  --gdb PORT          wait for avr-gdb on PORT (SIGTERM then ends the harness at\n"
            "                      once, without its exit line)\n"
            "  --hang-at-ms N      at N ms, hang the MCU in a loop with interrupts off (for the\n"
            "                      watchdog)\n"
            "  --imu ADDR          an MPU-6050 at I2C address ADDR (0x68 or 0x69) on the TWI, fed\n"
            "                      from stdin: \"imu AX AY AZ GX GY GZ\" (m/s^2, rad/s, its axes),\n"
            "                      \"imu counts AX AY AZ GX GY GZ\" (counts at +-4 g, +-500 deg/s),\n"
            "                      \"imu missing\", \"imu present\"; an imu_read line per data read\n"
            "  --lockstep          simulated time runs only up to the last \"run T_MS\" line on stdin,\n"
            "                      as fast as it can; then {\"event\": \"at\", \"t_ms\": T} and it waits\n");
}

int main(int argc, char **argv)
{
    static harness h;
    const char *pulses = NULL, *mcu = "atmega328p", *pin_list = "5,6,3";
    unsigned long freq = 16000000UL;
    double heartbeat_ms = 1000.0, duration_ms = 0, hang_ms = 0;
    int gdb_port = 0, imu_addr = 0;
    h.rx_events = 1;
    static const struct option opts[] = {
        {"pulses", required_argument, 0, 'p'}, {"changes-only", no_argument, 0, 'c'},
        {"heartbeat-ms", required_argument, 0, 'b'}, {"pins", required_argument, 0, 'P'},
        {"fast", no_argument, 0, 'f'}, {"realtime", no_argument, 0, 'r'},
        {"duration-ms", required_argument, 0, 'd'}, {"cpu-load", no_argument, 0, 'l'},
        {"no-rx-events", no_argument, 0, 'n'}, {"mcu", required_argument, 0, 'm'},
        {"freq", required_argument, 0, 'F'}, {"gdb", required_argument, 0, 'g'},
        {"hang-at-ms", required_argument, 0, 'H'}, {"imu", required_argument, 0, 'I'},
        {"lockstep", no_argument, 0, 'L'}, {"help", no_argument, 0, 'h'}, {0, 0, 0, 0}};
    int c;
    while ((c = getopt_long(argc, argv, "h", opts, NULL)) != -1) {
        switch (c) {
        case 'p': pulses = optarg; break;
        case 'c': h.changes_only = 1; break;
        case 'b': heartbeat_ms = atof(optarg); break;
        case 'P': pin_list = optarg; break;
        case 'f': h.fast = 1; break;
        case 'r': h.fast = 0; break;
        case 'd': duration_ms = atof(optarg); break;
        case 'l': h.cpu_load = 1; break;
        case 'n': h.rx_events = 0; break;
        case 'm': mcu = optarg; break;
        case 'F': freq = strtoul(optarg, NULL, 10); break;
        case 'g': gdb_port = atoi(optarg); break;
        case 'H': hang_ms = atof(optarg); break;
        case 'I': imu_addr = (int)strtol(optarg, NULL, 0); break;
        case 'L': h.lockstep = 1; break;
        case 'h': usage(stdout); return 0;
        default: usage(stderr); return 2;
        }
    }
    if (optind != argc - 1) {
        usage(stderr);
        return 2;
    }
    if (heartbeat_ms <= 0 || duration_ms < 0 || hang_ms < 0 || freq == 0)
        die("--heartbeat-ms and --freq must be positive, --duration-ms and --hang-at-ms not negative");
    if (imu_addr && imu_addr != 0x68 && imu_addr != 0x69)
        die("--imu: an MPU-6050's address is 0x68 or 0x69");

    avr_global_logger_set(log_to_stderr);
    elf_firmware_t f;
    memset(&f, 0, sizeof f);
    if (access(argv[optind], R_OK) != 0 || elf_read_firmware(argv[optind], &f) != 0) {
        fprintf(stderr, "harness: cannot read the firmware ELF %s\n", argv[optind]);
        return 2;
    }
    if (!f.mmcu[0])
        snprintf(f.mmcu, sizeof f.mmcu, "%s", mcu);
    if (!f.frequency)
        f.frequency = (uint32_t)freq;
    h.avr = avr_make_mcu_by_name(f.mmcu);
    if (!h.avr) {
        fprintf(stderr, "harness: simavr does not know the MCU %s\n", f.mmcu);
        return 2;
    }
    avr_init(h.avr);
    avr_load_firmware(h.avr, &f);
    h.avr->sleep = no_sleep;
    avr_cycle_timer_register(h.avr, h.avr->frequency / 1000, slice_tick, NULL);
    avr_extint_set_strict_lvl_trig(h.avr, 0, 0);
    avr_extint_set_strict_lvl_trig(h.avr, 1, 0);
    if (gdb_port) {
        /* simavr prints its "listening" line on stdout, which holds only JSON lines here */
        int saved = dup(STDOUT_FILENO);
        fflush(stdout);
        dup2(STDERR_FILENO, STDOUT_FILENO);
        h.avr->gdb_port = gdb_port;
        h.avr->state = cpu_Stopped;
        avr_gdb_init(h.avr);
        fflush(stdout);
        dup2(saved, STDOUT_FILENO);
        close(saved);
    }
    h.heartbeat_cycles = (avr_cycle_count_t)(heartbeat_ms * h.avr->frequency / 1000.0);
    h.stop_after = (avr_cycle_count_t)(duration_ms * h.avr->frequency / 1000.0);
    h.hang_at = (avr_cycle_count_t)(hang_ms * h.avr->frequency / 1000.0);

    char list[64];
    snprintf(list, sizeof list, "%s", pin_list);
    for (char *tok = strtok(list, ","); tok; tok = strtok(NULL, ",")) {
        char port;
        int bit, n = atoi(tok);
        if (h.n_pins == MAX_PINS || !port_of(n, &port, &bit)) {
            fprintf(stderr, "harness: --pins %s: %s is not an Arduino Uno pin 0..19 (at most %d)\n",
                    pin_list, tok, MAX_PINS);
            return 2;
        }
        pin_watch *p = &h.pins[h.n_pins++];
        p->h = &h;
        p->arduino_pin = n;
        p->last_us = -1;
        avr_irq_register_notify(avr_io_getirq(h.avr, AVR_IOCTL_IOPORT_GETIRQ(port), bit), on_pin, p);
    }

    h.uart = find_uart(h.avr);
    if (!h.uart)
        die("the MCU has no UART0");
    uint32_t flags = 0;
    avr_ioctl(h.avr, AVR_IOCTL_UART_GET_FLAGS('0'), &flags);
    flags &= ~(uint32_t)(AVR_UART_FLAG_STDIO | AVR_UART_FLAG_POLL_SLEEP);
    avr_ioctl(h.avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags);
    h.uart_in = avr_io_getirq(h.avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);
    avr_irq_register_notify(avr_io_getirq(h.avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT),
                            on_uart_out, &h);
    avr_irq_register_notify(avr_io_getirq(h.avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XON),
                            on_xon, &h);
    avr_irq_register_notify(avr_io_getirq(h.avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XOFF),
                            on_xoff, &h);
    h.fifo_read = h.uart->input.read;
    h.min_sp = 0xFFFF;
    if (imu_addr)
        mpu_attach(&h, imu_addr);
    if (imu_addr || h.lockstep) {
        fcntl(STDIN_FILENO, F_SETFL, fcntl(STDIN_FILENO, F_GETFL) | O_NONBLOCK);
        h.stdin_open = 1;
    }
    q_init(&h.to_mcu, 4096);
    q_init(&h.from_mcu, 65536);

    h.out = stdout;
    if (pulses && !(h.out = fopen(pulses, "w"))) {
        fprintf(stderr, "harness: cannot write %s: %s\n", pulses, strerror(errno));
        return 2;
    }
    setvbuf(h.out, NULL, _IOLBF, 0);

    struct sigaction sa;
    memset(&sa, 0, sizeof sa);
    sa.sa_handler = on_signal;
    /* simavr's gdb loop does not return while gdb holds the MCU: there a signal just ends us */
    if (!gdb_port) {
        sigaction(SIGTERM, &sa, NULL);
        sigaction(SIGINT, &sa, NULL);
    }
    signal(SIGPIPE, SIG_IGN);
    prctl(PR_SET_PDEATHSIG, SIGTERM); /* no orphaned simulator when whoever started it dies */

    open_pty(&h);
    int rc = run(&h);
    if (h.dropped_out)
        fprintf(stderr, "harness: %zu bytes from the MCU were dropped: nobody read the pty\n",
                h.dropped_out);
    fprintf(h.out, "{\"event\": \"exit\", \"t_ms\": %.4f, \"code\": %d, \"stack_bytes\": %d}\n",
            cycles_ms(&h, h.avr->cycle), rc, h.min_sp <= h.avr->ramend ? h.avr->ramend - h.min_sp : 0);
    fflush(h.out);
    if (h.out != stdout)
        fclose(h.out);
    close(h.master);
    close(h.slave);
    return rc;
}

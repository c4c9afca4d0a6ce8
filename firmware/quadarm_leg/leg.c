/* The leg firmware: servo pulses from Timer1, the serial protocol, silence, watchdog, sleep.
 * Everything the firmware guarantees is in firmware/PROTOCOL.md; how it does it is here.
 *
 * Pulses. Timer1 counts CPU cycles (no prescaler) and one compare interrupt walks through a
 * fixed schedule of eight events per 20 ms frame, each at most 64000 cycles after the last:
 * five 4 ms slots, the first three of which start with the rising edge of servo 0, 1, 2 and
 * hold its falling edge. Edge times advance by exact deltas, so the frame does not drift. The
 * compare fires EDGE_LEAD cycles before an edge and the routine waits on TCNT1 for the edge
 * itself, then writes a precomputed mask to a PINx register (which toggles the pin): a UART
 * interrupt or a short cli() that delays the routine does not delay the edge, so a pulse is
 * its delta in cycles (1/16 us) to within the few cycles of the wait loop, and exactly when
 * the CPU was asleep at both edges. Four milliseconds before each frame, with no edge due,
 * the routine takes the main loop's latest plan and moves each servo one frame's slew.
 *
 * Serial. The receive interrupt keeps whole frames only: it rewinds a frame that is too long
 * or does not fit in the buffer, and counts it, so the main loop sees complete frames and the
 * counters say exactly what was lost. */
#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/sleep.h>
#include <avr/wdt.h>

#include "config.h"
#include "imu.h"
#include "leg.h"
#include "proto.h"

#define FW_MAJOR 1
#define FW_MINOR 0
#define FW_PATCH 0

#define CYCLES_PER_US ((uint16_t)(F_CPU / 1000000UL))
#define SLOT_CYCLES 64000U /* 4 ms */
/* longer than the UART routines together (about 130 cycles) and short enough (16 us) that
 * a byte arriving at 1 Mbaud waits in the UART's two-byte buffer, not lost */
#define EDGE_LEAD 256U
#define FRAMES_PER_S 50U
#define ABS_MIN_US 400U
#define ABS_MAX_US 2600U

enum { F_DRIVING = 1, F_CONFIGURED = 2, F_HOLD = 4, F_RELAXED = 8, F_WATCHDOG = 16, F_SLEWING = 32, F_IMU_FAULT = 64 };
enum { E_OK = 0, E_OUT_OF_LIMITS = 1, E_BAD_CONFIG = 2, E_BAD_BAUD = 3, E_BAD_IMU = 4 };

/* ---- reset cause --------------------------------------------------------------------------
 * Optiboot (the Uno's bootloader) clears MCUSR and hands its old value over in r2. This runs
 * before the C runtime clears memory, and also stops the watchdog, which stays armed through a
 * watchdog reset and would otherwise bite again during start-up. */
uint8_t qa_reset_flags __attribute__((section(".noinit")));
void qa_early(void) __attribute__((naked, used, section(".init3")));
void qa_early(void)
{
    uint8_t from_boot;
    __asm__ __volatile__("mov %0, r2" : "=r"(from_boot));
    qa_reset_flags = MCUSR ? MCUSR : from_boot;
    MCUSR = 0;
    wdt_disable();
}

/* ---- pulses ------------------------------------------------------------------------------- */
enum { PLAN_DRIVE = 1, PLAN_FROZEN = 2 };

typedef struct plan {
    uint16_t target[QA_N_SERVOS]; /* cycles */
    uint16_t step_q[QA_N_SERVOS]; /* slew per frame: step_q + step_r / 50 cycles */
    uint8_t step_r[QA_N_SERVOS];
    uint8_t mode;
} plan;

static volatile uint8_t *const pin_reg[QA_N_SERVOS] = {&QA_SERVO0_PIN, &QA_SERVO1_PIN, &QA_SERVO2_PIN};
static const uint8_t pin_mask[QA_N_SERVOS] = {_BV(QA_SERVO0_BIT), _BV(QA_SERVO1_BIT), _BV(QA_SERVO2_BIT)};

/* main loop -> ISR: pub is complete whenever pub_ready is 1 (main clears it while writing) */
static plan pub;
static volatile uint8_t pub_ready;
/* ISR state */
static plan act;
static uint16_t cur[QA_N_SERVOS]; /* cycles; 0 until the first command: that one is a jump */
static uint8_t slew_acc[QA_N_SERVOS];
static uint8_t event_no;
static volatile uint8_t *next_pin = &QA_SERVO0_PIN;
static uint8_t next_mask;
/* ISR -> main loop: shown[] with the seqlock frame_seq, the clock with interrupts off */
static volatile uint16_t shown[QA_N_SERVOS]; /* cycles driven this frame, 0 if not driven */
static volatile uint8_t frame_seq;
static volatile uint32_t slot_count;
static volatile uint16_t slot_edge; /* TCNT1 when the current 4 ms slot began */
static uint16_t edge_at;             /* TCNT1 of the next edge */

static void frame_update(void)
{
    if (pub_ready) {
        act = pub;
        pub_ready = 0;
    }
    uint8_t drive = act.mode & PLAN_DRIVE;
    for (uint8_t k = 0; k < QA_N_SERVOS; k++) {
        uint16_t c = cur[k], t = act.target[k];
        if (drive && c == 0) {
            c = t;
        } else if (drive && !(act.mode & PLAN_FROZEN) && c != t) {
            uint16_t step = act.step_q[k];
            uint8_t a = (uint8_t)(slew_acc[k] + act.step_r[k]);
            if (a >= FRAMES_PER_S) {
                a -= FRAMES_PER_S;
                step++;
            }
            slew_acc[k] = a;
            if (c < t)
                c = (uint16_t)(t - c) > step ? c + step : t;
            else
                c = (uint16_t)(c - t) > step ? c - step : t;
        }
        cur[k] = c;
        shown[k] = drive ? c : 0;
    }
    frame_seq++;
}

ISR(TIMER1_COMPA_vect)
{
    uint16_t at = edge_at;
    while ((int16_t)(TCNT1 - at) < 0) {
    }
    *next_pin = next_mask; /* the edge */
    uint8_t e = event_no;
    uint8_t k = e >> 1;
    uint16_t delta;
    if (!(e & 1) || e == 7) { /* a slot starts */
        slot_edge = at;
        slot_count++;
    }
    if (e < 6 && !(e & 1)) { /* servo k rose: its fall is next */
        delta = cur[k] ? cur[k] : 1500U * CYCLES_PER_US;
        next_pin = pin_reg[k];
        next_mask = shown[k] ? pin_mask[k] : 0;
    } else if (e < 6) { /* servo k fell: the next slot starts */
        delta = SLOT_CYCLES - (cur[k] ? cur[k] : 1500U * CYCLES_PER_US);
        if (k + 1 < QA_N_SERVOS) {
            next_pin = pin_reg[k + 1];
            next_mask = shown[k + 1] ? pin_mask[k + 1] : 0;
        } else {
            next_mask = 0;
        }
    } else if (e == 6) {
        delta = SLOT_CYCLES;
        next_mask = 0;
    } else {
        /* the last slot: plan the next frame, whose first edge (servo 0 rising) is 4 ms away.
         * With interrupts on, as it takes a few hundred cycles: at 1 Mbaud the UART's own
         * buffer holds only 30 us of bytes. */
        edge_at = at + SLOT_CYCLES;
        OCR1A = at + SLOT_CYCLES - EDGE_LEAD;
        event_no = 0;
        sei();
        frame_update();
        next_pin = pin_reg[0];
        next_mask = shown[0] ? pin_mask[0] : 0;
        return;
    }
    edge_at = at + delta;
    OCR1A = at + delta - EDGE_LEAD;
    event_no = e + 1;
}

/* The barriers keep the compiler from moving the copy across the flag (pub is not volatile). */
static void publish(const plan *p)
{
    pub_ready = 0;
    __asm__ __volatile__("" ::: "memory");
    pub = *p;
    __asm__ __volatile__("" ::: "memory");
    pub_ready = 1;
}

/* With interrupts off: the pulse routine also reads TCNT1, through the same TEMP register. */
static uint32_t uptime_ms(void)
{
    uint8_t sreg = SREG;
    cli();
    uint32_t slots = slot_count;
    uint16_t in_slot = TCNT1 - slot_edge;
    SREG = sreg;
    return slots * 4 + in_slot / (uint16_t)(F_CPU / 1000UL);
}

uint32_t leg_uptime_ms(void) { return uptime_ms(); }

static void driven_now(uint16_t us[QA_N_SERVOS])
{
    uint8_t s;
    do {
        s = frame_seq;
        for (uint8_t k = 0; k < QA_N_SERVOS; k++)
            us[k] = shown[k];
    } while (s != frame_seq);
}

/* ---- serial ------------------------------------------------------------------------------- */
#define RX_SIZE 64
#define TX_SIZE 64
/* the frame being received: fine, to be dropped as a frame error, or dropped for want of room */
enum { RX_OK, RX_BROKEN, RX_OVERRUN };

static uint8_t rx_buf[RX_SIZE];
static volatile uint8_t rx_w, rx_commit, rx_r;
static uint8_t rx_len, rx_mode;
static volatile uint8_t isr_frame_errors, isr_overruns; /* wrap; harvested by the main loop */
static uint8_t tx_buf[TX_SIZE];
static volatile uint8_t tx_w, tx_r;

static void rx_drop(uint8_t why)
{
    if (rx_mode == RX_OK)
        rx_mode = why;
    rx_w = rx_commit;
}

ISR(USART_RX_vect)
{
    uint8_t status = UCSR0A;
    uint8_t b = UDR0;
    if (status & _BV(DOR0)) /* the UART itself lost a byte before this one */
        rx_drop(RX_OVERRUN);
    if (status & _BV(FE0)) /* noise, or a wrong baud rate */
        rx_drop(RX_BROKEN);
    if (b == 0) {
        uint8_t w = rx_w, n = (uint8_t)((w + 1) & (RX_SIZE - 1));
        if (rx_mode == RX_OK && rx_len) {
            if (n == rx_r) {
                rx_drop(RX_OVERRUN);
            } else {
                rx_buf[w] = 0;
                rx_w = rx_commit = n;
            }
        }
        if (rx_mode == RX_OVERRUN)
            isr_overruns++;
        else if (rx_mode != RX_OK)
            isr_frame_errors++;
        rx_mode = RX_OK;
        rx_len = 0;
        return;
    }
    if (rx_mode != RX_OK)
        return;
    if (++rx_len > PROTO_MAX_WIRE) {
        rx_drop(RX_BROKEN);
        return;
    }
    uint8_t w = rx_w, n = (uint8_t)((w + 1) & (RX_SIZE - 1));
    if (n == rx_r) {
        rx_drop(RX_OVERRUN);
        return;
    }
    rx_buf[w] = b;
    rx_w = n;
}

ISR(USART_UDRE_vect)
{
    uint8_t r = tx_r;
    if (r == tx_w) {
        UCSR0B &= (uint8_t)~_BV(UDRIE0);
        return;
    }
    UDR0 = tx_buf[r];
    tx_r = (uint8_t)((r + 1) & (TX_SIZE - 1));
}

static void tx_put(uint8_t b)
{
    uint8_t n = (uint8_t)((tx_w + 1) & (TX_SIZE - 1));
    while (n == tx_r) { /* full: the UDRE interrupt that frees a byte wakes us */
        wdt_reset();
        sleep_mode();
    }
    tx_buf[tx_w] = b;
    tx_w = n;
    UCSR0B |= _BV(UDRIE0); /* racing the ISR's clear is harmless: it sets a bit that may stay set */
}

static uint16_t ubrr_for(uint32_t baud)
{
    /* U2X: UBRR = F_CPU / (8 baud) - 1, rounded (115200 -> 16, 2.1 % fast, as Arduino does) */
    return (uint16_t)((F_CPU + 4 * baud) / (8 * baud) - 1);
}

/* ---- protocol ----------------------------------------------------------------------------- */
static struct {
    uint16_t min_us[QA_N_SERVOS], max_us[QA_N_SERVOS], slew_us_s[QA_N_SERVOS];
    uint16_t hold_ms, relax_ms;
} lim = {QA_MIN_US, QA_MAX_US, QA_SLEW_US_S, QA_HOLD_MS, QA_RELAX_MS};

static plan want;               /* what the main loop asks of the ISR */
static uint8_t flags;           /* CONFIGURED, HOLD, RELAXED, WATCHDOG (DRIVING, SLEWING: live) */
static uint16_t crc_errors, frame_errors, rx_overruns, rejected;
static uint8_t seen_frame_errors, seen_overruns;
static uint32_t last_valid_ms;
static uint16_t pending_ubrr;   /* a SET_BAUD waiting for its reply to leave, 0 if none */
static uint8_t frame_buf[PROTO_MAX_WIRE];
static uint8_t frame_n;

static void sat_add(uint16_t *c, uint8_t n)
{
    *c = (uint16_t)(*c + n) < *c ? 0xFFFF : (uint16_t)(*c + n);
}

static void set_steps(void)
{
    for (uint8_t k = 0; k < QA_N_SERVOS; k++) {
        uint32_t per_s = (uint32_t)lim.slew_us_s[k] * CYCLES_PER_US;
        want.step_q[k] = (uint16_t)(per_s / FRAMES_PER_S);
        want.step_r[k] = (uint8_t)(per_s % FRAMES_PER_S);
    }
}

static void reply(uint8_t type, uint16_t seq, const uint8_t *payload, uint8_t len)
{
    uint8_t wire[PROTO_MAX_WIRE + 1];
    uint8_t n = proto_encode(type, seq, payload, len, wire);
    for (uint8_t i = 0; i < n; i++)
        tx_put(wire[i]);
}

static void reply_status(uint16_t seq, uint8_t error)
{
    uint8_t p[20];
    uint16_t us[QA_N_SERVOS];
    uint8_t f = flags, slewing = 0;
    driven_now(us);
    for (uint8_t k = 0; k < QA_N_SERVOS; k++) {
        if (us[k]) {
            f |= F_DRIVING;
            if (us[k] != want.target[k] && !(want.mode & PLAN_FROZEN))
                slewing = 1;
        }
        proto_put_u16(p + 2 * k, (uint16_t)((us[k] + CYCLES_PER_US / 2) / CYCLES_PER_US));
    }
    if (slewing)
        f |= F_SLEWING;
    if (imu_faulty())
        f |= F_IMU_FAULT;
    p[6] = f;
    p[7] = error;
    proto_put_u16(p + 8, crc_errors);
    proto_put_u16(p + 10, frame_errors);
    proto_put_u16(p + 12, rx_overruns);
    proto_put_u16(p + 14, rejected);
    proto_put_u32(p + 16, uptime_ms());
    reply(PROTO_STATUS, seq, p, sizeof p);
}

static uint8_t set_pulses(const uint8_t *p)
{
    uint16_t us[QA_N_SERVOS];
    for (uint8_t k = 0; k < QA_N_SERVOS; k++) {
        us[k] = proto_get_u16(p + 2 * k);
        if (us[k] < lim.min_us[k] || us[k] > lim.max_us[k])
            return E_OUT_OF_LIMITS;
    }
    for (uint8_t k = 0; k < QA_N_SERVOS; k++)
        want.target[k] = us[k] * CYCLES_PER_US;
    want.mode = PLAN_DRIVE;
    flags &= (uint8_t)~F_RELAXED;
    publish(&want);
    return E_OK;
}

static uint8_t configure(const uint8_t *p)
{
    uint16_t v[11];
    for (uint8_t i = 0; i < 11; i++)
        v[i] = proto_get_u16(p + 2 * i);
    for (uint8_t k = 0; k < QA_N_SERVOS; k++) {
        uint16_t lo = v[k], hi = v[3 + k];
        if (lo > hi || lo < ABS_MIN_US || hi > ABS_MAX_US || v[6 + k] == 0)
            return E_BAD_CONFIG;
    }
    if (v[9] == 0 || v[10] < v[9])
        return E_BAD_CONFIG;
    /* while holding, the target is where each servo stands: one outside the new limits moves
     * inside them, the others stay */
    uint16_t held[QA_N_SERVOS];
    uint8_t holding = (want.mode & (PLAN_DRIVE | PLAN_FROZEN)) == (PLAN_DRIVE | PLAN_FROZEN);
    driven_now(held);
    for (uint8_t k = 0; k < QA_N_SERVOS; k++) {
        lim.min_us[k] = v[k];
        lim.max_us[k] = v[3 + k];
        lim.slew_us_s[k] = v[6 + k];
        /* a target the new limits exclude is moved inside them, at the new slew rate */
        uint16_t lo = v[k] * CYCLES_PER_US, hi = v[3 + k] * CYCLES_PER_US;
        if (holding && held[k])
            want.target[k] = held[k];
        if (want.target[k] < lo)
            want.target[k] = lo;
        if (want.target[k] > hi)
            want.target[k] = hi;
    }
    if (holding)
        want.mode &= (uint8_t)~PLAN_FROZEN;
    lim.hold_ms = v[9];
    lim.relax_ms = v[10];
    set_steps();
    flags |= F_CONFIGURED;
    publish(&want);
    return E_OK;
}

static uint8_t set_baud(const uint8_t *p)
{
    uint32_t baud = proto_get_u32(p);
    if (baud != 115200UL && baud != 250000UL && baud != 500000UL && baud != 1000000UL)
        return E_BAD_BAUD;
    pending_ubrr = ubrr_for(baud);
    return E_OK;
}

/* a command answered by STATUS: returns its last_error */
static uint8_t command(const proto_frame *f)
{
    switch (f->type) {
    case PROTO_SET_PULSES:
        return set_pulses(f->payload);
    case PROTO_RELAX:
        want.mode &= (uint8_t)~PLAN_DRIVE;
        flags |= F_RELAXED;
        publish(&want);
        return E_OK;
    case PROTO_CONFIGURE:
        return configure(f->payload);
    case PROTO_SET_BAUD:
        return set_baud(f->payload);
    case PROTO_IMU_SETUP:
        return imu_setup(f->payload) ? E_BAD_IMU : E_OK;
    default: /* STATUS_REQ */
        return E_OK;
    }
}

static void handle(const uint8_t *wire, uint8_t n)
{
    proto_frame f;
    enum proto_result r = proto_decode(wire, n, &f);
    if (r == PROTO_ERR_CRC) {
        sat_add(&crc_errors, 1);
        return;
    }
    if (r != PROTO_OK || f.type >= PROTO_HELLO_REPLY) { /* a reply type is no command */
        sat_add(&frame_errors, 1);
        return;
    }
    last_valid_ms = uptime_ms();
    if (f.type == PROTO_HELLO) {
        static const uint8_t pins[QA_N_SERVOS] = QA_SERVO_PINS;
        uint8_t p[9] = {PROTO_VERSION, FW_MAJOR, FW_MINOR, FW_PATCH, QA_N_SERVOS,
                        pins[0], pins[1], pins[2], (uint8_t)(F_CPU / 1000000UL)};
        reply(PROTO_HELLO_REPLY, f.seq, p, sizeof p);
    } else if (f.type == PROTO_PING) {
        uint8_t p[4];
        proto_put_u32(p, last_valid_ms);
        reply(PROTO_PONG, f.seq, p, sizeof p);
    } else if (f.type == PROTO_IMU_REQ) {
        uint8_t p[IMU_PAYLOAD];
        imu_payload(p);
        reply(PROTO_IMU, f.seq, p, sizeof p);
    } else {
        uint8_t err = command(&f);
        if (err)
            sat_add(&rejected, 1);
        UCSR0A = _BV(U2X0) | _BV(TXC0); /* clears TXC: set again when this reply has left */
        reply_status(f.seq, err);
    }
    /* the host is back: this reply still said HOLD (the frame ended a silence), the next will not */
    flags &= (uint8_t)~F_HOLD;
}

static void watch_silence(void)
{
    uint32_t silent = uptime_ms() - last_valid_ms;
    if (silent >= lim.relax_ms && (want.mode & PLAN_DRIVE)) {
        want.mode &= (uint8_t)~PLAN_DRIVE;
        flags |= F_RELAXED | F_HOLD;
        publish(&want);
    } else if (silent >= lim.hold_ms && !(flags & F_HOLD)) {
        flags |= F_HOLD;
        want.mode |= PLAN_FROZEN; /* until the next SET_PULSES, even if the host comes back */
        publish(&want);
    }
}

static void switch_baud_when_sent(void)
{
    if (pending_ubrr && tx_r == tx_w && (UCSR0A & _BV(TXC0))) {
        UBRR0 = pending_ubrr;
        pending_ubrr = 0;
    }
}

void leg_setup(void)
{
    TIMSK0 = 0;
    if (qa_reset_flags & _BV(WDRF))
        flags |= F_WATCHDOG;
    QA_SERVO0_PORT &= (uint8_t)~_BV(QA_SERVO0_BIT);
    QA_SERVO1_PORT &= (uint8_t)~_BV(QA_SERVO1_BIT);
    QA_SERVO2_PORT &= (uint8_t)~_BV(QA_SERVO2_BIT);
    QA_SERVO0_DDR |= _BV(QA_SERVO0_BIT);
    QA_SERVO1_DDR |= _BV(QA_SERVO1_BIT);
    QA_SERVO2_DDR |= _BV(QA_SERVO2_BIT);
    set_steps();

    cli();
    TCCR1A = 0;
    TCCR1B = 0;
    TCNT1 = 0;
    edge_at = 1000; /* the first event plans the first frame */
    OCR1A = 1000 - EDGE_LEAD;
    event_no = 7;
    TIFR1 = _BV(OCF1A);
    TIMSK1 = _BV(OCIE1A);
    TCCR1B = _BV(CS10);

    UCSR0A = _BV(U2X0);
    UBRR0 = ubrr_for(115200UL);
    UCSR0C = _BV(UCSZ01) | _BV(UCSZ00);
    UCSR0B = _BV(RXEN0) | _BV(TXEN0) | _BV(RXCIE0);
    sei();

    wdt_enable(WDTO_120MS);
    set_sleep_mode(SLEEP_MODE_IDLE);
}

void leg_poll(void)
{
    wdt_reset();
    uint8_t v = isr_frame_errors;
    sat_add(&frame_errors, (uint8_t)(v - seen_frame_errors));
    seen_frame_errors = v;
    v = isr_overruns;
    sat_add(&rx_overruns, (uint8_t)(v - seen_overruns));
    seen_overruns = v;

    while (rx_r != rx_commit) {
        uint8_t r = rx_r, b = rx_buf[r];
        rx_r = (uint8_t)((r + 1) & (RX_SIZE - 1));
        if (b) {
            frame_buf[frame_n++] = b; /* the ISR passes no frame longer than PROTO_MAX_WIRE */
        } else {
            handle(frame_buf, frame_n);
            frame_n = 0;
        }
    }
    watch_silence();
    switch_baud_when_sent();
    imu_poll();

    /* sleep until an interrupt; the check and the sleep are atomic, so no frame waits */
    cli();
    if (rx_r == rx_commit && !pending_ubrr) {
        sleep_enable();
        sei();
        sleep_cpu();
        sleep_disable();
    }
    sei();
}

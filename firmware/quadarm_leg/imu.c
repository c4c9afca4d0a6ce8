/* The MPU-6050 driver: see imu.h and firmware/PROTOCOL.md (IMU_SETUP, IMU).
 *
 * Nothing here waits for the bus. The TWI interrupt runs one transfer at a time (write a
 * register, or write a register address and read bytes from it: START, address, bytes,
 * repeated START, STOP) and only flags its end; the main loop starts a transfer when Timer2's
 * 1 ms tick says it is due, and a transfer still running when the next is due has timed out:
 * the TWI is switched off and on again and the state says BUS_ERROR. A chip that does not
 * acknowledge its address is MISSING; both are tried again every RETRY_MS, so a chip plugged
 * back in comes back by itself.
 *
 * Both timers' interrupts are short (Timer2's counts, the TWI's moves one byte) and Timer2's
 * has the higher priority than Timer1's pulse routine, whose compare comes EDGE_LEAD (256)
 * cycles before each edge: one of these routines running when the compare fires delays the
 * routine, not the edge. */
#include <avr/interrupt.h>
#include <avr/io.h>

#include "imu.h"
#include "leg.h"
#include "proto.h"

#define MPU_SMPLRT_DIV 0x19
#define MPU_CONFIG 0x1A
#define MPU_GYRO_CONFIG 0x1B
#define MPU_ACCEL_CONFIG 0x1C
#define MPU_ACCEL_XOUT_H 0x3B
#define MPU_PWR_MGMT_1 0x6B
#define MPU_WHO_AM_I 0x75
#define MPU_ID 0x68

#define RETRY_MS 200
#define TWBR_400KHZ 12 /* SCL = F_CPU / (16 + 2 TWBR) */

enum { S_OFF, S_STARTING, S_OK, S_MISSING, S_WRONG_CHIP, S_BUS_ERROR };
enum { P_NONE, P_WHO, P_SETUP, P_SAMPLE }; /* the transfer running */
enum { R_OK, R_NACK, R_FAILED };

/* the setup: WHO_AM_I, then wake it (clock from the X gyro's PLL), the sample rate (set per
 * IMU_SETUP), DLPF 3 (44 Hz accelerometer, 42 Hz gyro, 1 kHz internal rate), +-500 deg/s, +-4 g */
static const uint8_t setup_reg[] = {MPU_PWR_MGMT_1, MPU_SMPLRT_DIV, MPU_CONFIG, MPU_GYRO_CONFIG, MPU_ACCEL_CONFIG};
static uint8_t setup_val[] = {0x01, 0, 0x03, 0x08, 0x08};
#define STEP_SAMPLE (1 + sizeof setup_reg) /* step 0: WHO_AM_I, 1..5: setup_reg, then samples */

/* the transfer: TWI interrupt <-> main loop */
static volatile uint8_t tw_busy, tw_result;
static uint8_t tw_sla, tw_reg, tw_val, tw_n, tw_i, tw_phase;
static uint8_t tw_buf[14];

static volatile uint8_t ticks; /* Timer2, 1 kHz */

static uint8_t state, address, period_ms;
static uint8_t step, pending, wait, last_tick;
static uint32_t started_ms, sample_ms;
static uint16_t count;
static int16_t accel[3], gyro[3];

ISR(TIMER2_COMPA_vect) { ticks++; }

#define TW_GO(extra) (TWCR = _BV(TWINT) | _BV(TWEN) | _BV(TWIE) | (extra))

static void tw_end(uint8_t result)
{
    TWCR = _BV(TWINT) | _BV(TWEN) | _BV(TWSTO);
    tw_result = result;
    tw_busy = 0;
}

/* Phases: 0 START sent, 1 SLA+W sent, 2 register sent, 3 value sent, 4 repeated START sent,
 * 5 SLA+R sent, 6 receiving. An ACK after SLA+W is 0x18 (simavr says 0x28); a NACK 0x20/0x30. */
ISR(TWI_vect)
{
    uint8_t s = TWSR & 0xF8;
    switch (tw_phase) {
    case 0:
    case 4:
        if (s != 0x08 && s != 0x10)
            break;
        TWDR = (uint8_t)(tw_sla << 1) | (tw_phase == 4);
        tw_phase++;
        TW_GO(0);
        return;
    case 1:
        if (s == 0x20 || s == 0x30) {
            tw_end(R_NACK);
            return;
        }
        if (s != 0x18 && s != 0x28)
            break;
        TWDR = tw_reg;
        tw_phase = 2;
        TW_GO(0);
        return;
    case 2:
        if (s != 0x28)
            break;
        if (!tw_n) {
            TWDR = tw_val;
            tw_phase = 3;
            TW_GO(0);
        } else {
            tw_phase = 4;
            TW_GO(_BV(TWSTA));
        }
        return;
    case 3:
        tw_end(s == 0x28 ? R_OK : R_FAILED);
        return;
    case 5:
        if (s == 0x48) {
            tw_end(R_NACK);
            return;
        }
        if (s != 0x40)
            break;
        tw_phase = 6;
        TW_GO(tw_n > 1 ? _BV(TWEA) : 0);
        return;
    case 6:
        if (s != 0x50 && s != 0x58)
            break;
        tw_buf[tw_i++] = TWDR;
        if (tw_i == tw_n) {
            tw_end(R_OK);
            return;
        }
        TW_GO(tw_i + 1 < tw_n ? _BV(TWEA) : 0);
        return;
    }
    tw_end(R_FAILED);
}

/* n = 0: write val to reg; else read n bytes from reg on */
static void tw_start(uint8_t reg, uint8_t val, uint8_t n)
{
    tw_reg = reg;
    tw_val = val;
    tw_n = n;
    tw_i = 0;
    tw_phase = 0;
    tw_busy = 1;
    TWCR = _BV(TWINT) | _BV(TWSTA) | _BV(TWEN) | _BV(TWIE);
}

static void bus_on(void)
{
    TWBR = TWBR_400KHZ;
    TWSR = 0; /* prescaler 1 */
    TWCR = _BV(TWEN);
}

uint8_t imu_setup(const uint8_t *p)
{
    uint8_t a = p[0];
    uint16_t rate = proto_get_u16(p + 1);
    if ((a && a != 0x68 && a != 0x69) || rate < 100 || rate > 500 || 1000 % rate)
        return 1;
    TIMSK2 = 0;
    TWCR = 0;
    tw_busy = 0;
    pending = P_NONE;
    count = 0;
    address = a;
    if (!a) {
        state = S_OFF;
        return 0;
    }
    tw_sla = a;
    period_ms = (uint8_t)(1000 / rate);
    setup_val[1] = period_ms - 1; /* the chip samples at 1 kHz / (1 + SMPLRT_DIV): the same rate */
    state = S_STARTING;
    step = 0;
    wait = 0;
    bus_on();
    /* Timer2: CTC, prescaler 64, 250 counts: 1 kHz */
    TCCR2A = _BV(WGM21);
    TCCR2B = _BV(CS22);
    OCR2A = 249;
    TCNT2 = 0;
    last_tick = ticks;
    TIFR2 = _BV(OCF2A);
    TIMSK2 = _BV(OCIE2A);
    return 0;
}

static void fail(uint8_t why)
{
    state = why;
    step = 0;
    wait = RETRY_MS;
}

/* a finished transfer: what it means for the driver */
static void finished(void)
{
    uint8_t what = pending;
    pending = P_NONE;
    if (tw_result != R_OK) {
        fail(tw_result == R_NACK ? S_MISSING : S_BUS_ERROR);
        return;
    }
    if (what == P_WHO && tw_buf[0] != MPU_ID) {
        fail(S_WRONG_CHIP);
        return;
    }
    if (what == P_SAMPLE) {
        for (uint8_t k = 0; k < 3; k++) {
            accel[k] = (int16_t)((tw_buf[2 * k] << 8) | tw_buf[2 * k + 1]);
            gyro[k] = (int16_t)((tw_buf[8 + 2 * k] << 8) | tw_buf[9 + 2 * k]); /* 6, 7: temperature */
        }
        sample_ms = started_ms;
        count++;
        state = S_OK;
    }
}

void imu_poll(void)
{
    if (!address)
        return;
    if (pending && !tw_busy)
        finished();
    uint8_t t = ticks;
    if ((uint8_t)(t - last_tick) < wait)
        return;
    last_tick = t;
    if (pending) { /* still running a whole period later: the bus is stuck */
        TWCR = 0;
        tw_busy = 0;
        pending = 0;
        bus_on();
        fail(S_BUS_ERROR);
        return;
    }
    wait = 1;
    if (step == 0) {
        pending = P_WHO;
        tw_start(MPU_WHO_AM_I, 0, 1);
        step++;
    } else if (step < STEP_SAMPLE) {
        pending = P_SETUP;
        tw_start(setup_reg[step - 1], setup_val[step - 1], 0);
        step++;
    } else {
        pending = P_SAMPLE;
        started_ms = leg_uptime_ms();
        tw_start(MPU_ACCEL_XOUT_H, 0, 14);
        wait = period_ms;
    }
}

uint8_t imu_faulty(void) { return state >= S_MISSING; }

void imu_payload(uint8_t *p)
{
    for (uint8_t k = 0; k < 3; k++) {
        proto_put_u16(p + 2 * k, (uint16_t)accel[k]);
        proto_put_u16(p + 6 + 2 * k, (uint16_t)gyro[k]);
    }
    proto_put_u32(p + 12, sample_ms);
    proto_put_u16(p + 16, count);
    p[18] = state;
}

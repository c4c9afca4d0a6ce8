/* The MPU-6050 driver (imu.c): the chip on the TWI pins (A4 SDA, A5 SCL), read on a 1 ms tick
 * of Timer2, never waited for. Off until the host sends IMU_SETUP (firmware/PROTOCOL.md). */
#ifndef QUADARM_IMU_H
#define QUADARM_IMU_H

#include <stdint.h>

#define IMU_PAYLOAD 19

/* IMU_SETUP's payload (address u8, rate_hz u16): 0 when accepted, else a reason for BAD_IMU
 * (an address other than 0, 0x68, 0x69, or a rate that is not 1000 Hz over 2..10 ms). */
uint8_t imu_setup(const uint8_t *payload);
/* One step of the driver, from the main loop: takes a finished transfer's bytes, and starts the
 * next transfer when its tick has come (a transfer still running then has timed out). */
void imu_poll(void);
/* The IMU frame's payload: the newest sample, its uptime stamp, the sample count, the state. */
void imu_payload(uint8_t *p);
/* 1 while the chip is set up and missing, not an MPU-6050 or on a failing bus (STATUS flag IMU_FAULT) */
uint8_t imu_faulty(void);

#endif

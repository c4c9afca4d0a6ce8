/* The leg firmware proper (leg.c), called from the sketch's setup() and loop(). */
#ifndef QUADARM_LEG_H
#define QUADARM_LEG_H

#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

/* Takes over Timer1 (servo pulses and the clock), the UART and the watchdog; stops the
 * Arduino core's Timer0 tick, whose interrupt would shift the pulse edges. */
void leg_setup(void);
/* One pass of the main loop: answer received frames, watch the silence, then sleep until
 * the next interrupt. */
void leg_poll(void);
/* Milliseconds since reset, from Timer1's 4 ms slots (the stamp of PONG, STATUS and IMU). */
uint32_t leg_uptime_ms(void);

#ifdef __cplusplus
}
#endif

#endif

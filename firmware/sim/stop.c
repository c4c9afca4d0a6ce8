/* A firmware that stops at once (interrupts off, then sleep, which nothing can end): the
 * harness must exit non-zero and say why. Used by tests/test_firmware_sim.py. */
#include <avr/interrupt.h>
#include <avr/sleep.h>

int main(void)
{
    cli();
    sleep_enable();
    sleep_cpu();
    for (;;) {
    }
}

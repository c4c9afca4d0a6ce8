// quadarm leg firmware: one leg's three hobby servos (t1, t2, t3 on pins 5, 6 and 3 of the
// seed robot), commanded over the serial line with the protocol of firmware/PROTOCOL.md.
//
// Open this folder in the Arduino IDE, choose the board "Arduino Uno" (or Nano, ATmega328P)
// and upload. No library is needed: the pulses come from Timer1 (leg.c), not from Servo.
// The pins, pulse limits and slew rates are in config.h, generated from the robot
// description (core/robots/seed.toml) by firmware/gen_config.py: edit the TOML, not it.

#include "leg.h"

void setup() { leg_setup(); }

void loop() { leg_poll(); }

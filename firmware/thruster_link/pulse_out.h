// pulse_out.h — RC pulse outputs (servos, ESCs) for the thruster board, issue #22.
//
// What the Arduino Servo library does for this sketch, written for it (Debian's
// arduino-core-avr has no Servo library, and the image CI tests is the image the lab
// flashes): every channel gets one high pulse per 20 ms frame, the channels one after the
// other, timed by Timer5 (16 bit, clk/8 = 0.5 us ticks at 16 MHz, the Servo library's
// resolution). Each edge is scheduled from the previous compare value, not from a
// read of the counter, so interrupt latency shifts both edges of a pulse alike and the
// frame does not drift. Timer5 is what the Servo library also takes first on a Mega; it
// costs analogWrite() on pins 44-46.
#pragma once

#include <Arduino.h>

const uint8_t PULSE_OUT_CHANNELS = 8;    // 8 x 2400 us still fit in one 20 ms frame
const uint16_t PULSE_OUT_MIN_US = 544;   // the Servo library's default range
const uint16_t PULSE_OUT_MAX_US = 2400;
const uint16_t PULSE_OUT_FRAME_US = 20000;

class PulseOut {
 public:
  // Claims a channel on `pin` (made an output, low) with its first pulse width; false when
  // all channels are taken. The frame timer starts with the first channel.
  bool attach(uint8_t pin, uint16_t us);
  // Width of this channel's pulses from its next pulse on, clamped to [MIN, MAX] us.
  void writeMicroseconds(uint16_t us);
  uint16_t readMicroseconds() const;

 private:
  uint8_t ch_ = 0xFF;
};

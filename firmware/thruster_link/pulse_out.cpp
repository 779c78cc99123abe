// pulse_out.cpp — see pulse_out.h.
#include "pulse_out.h"

#include <util/atomic.h>

namespace {

struct Channel {
  volatile uint8_t *out;  // PORTx of the pin
  uint8_t mask;           // its bit
  uint16_t ticks;         // pulse width in timer ticks (0.5 us)
};

const uint8_t GAP = 0xFF;                   // no pulse high: waiting for the next frame
const uint16_t TICKS_PER_US = F_CPU / 8 / 1000000UL;
static_assert(F_CPU == 16000000UL, "pulse_out assumes a 16 MHz clock (0.5 us ticks)");
static_assert(PULSE_OUT_CHANNELS * (uint32_t)PULSE_OUT_MAX_US < PULSE_OUT_FRAME_US,
              "all pulses must fit in one frame");

Channel channels[PULSE_OUT_CHANNELS];
volatile uint8_t count = 0;   // channels attached
volatile uint8_t current = GAP;
uint16_t at = 0;              // timer value of the compare that is due / just fired
uint16_t frameStart = 0;      // timer value at which the current frame began

// The two edges the next compare match makes, worked out by the match before it: the ISR
// starts with the same straight-line code on every path (two read-modify-writes, a no-op
// where there is no edge), so every edge comes the same number of cycles after its match
// and every pulse is its ticks long, whichever channel, port or path.
volatile uint8_t *edgeEndOut;
uint8_t edgeEndKeep = 0xFF;
volatile uint8_t *edgeStartOut;
uint8_t edgeStartSet = 0;

uint16_t clampTicks(uint16_t us) {
  if (us < PULSE_OUT_MIN_US) us = PULSE_OUT_MIN_US;
  if (us > PULSE_OUT_MAX_US) us = PULSE_OUT_MAX_US;
  return us * TICKS_PER_US;
}

void startTimer() {
  edgeEndOut = edgeStartOut = channels[0].out;
  edgeEndKeep = 0xFF;
  edgeStartSet = channels[0].mask;
  TCCR5A = 0;               // normal mode (init() left Timer5 in 8-bit PWM)
  TCCR5B = _BV(CS51);       // clk/8
  at = TCNT5 + 100;         // first frame 50 us from now
  OCR5A = at;
  TIFR5 = _BV(OCF5A);       // a stale match flag would fire at once
  TIMSK5 |= _BV(OCIE5A);
}

}  // namespace

ISR(TIMER5_COMPA_vect) {
  volatile uint8_t *endOut = edgeEndOut, *startOut = edgeStartOut;
  uint8_t keep = edgeEndKeep, set = edgeStartSet;
  *endOut = *endOut & keep;                // end of the current pulse ...
  *startOut = *startOut | set;             // ... and start of the next one, 5 cycles on
  uint8_t c = current;
  uint8_t n = (c == GAP) ? 0 : c + 1;
  if (c == GAP) frameStart = at;
  if (n < count) {
    at += channels[n].ticks;
    current = n;
  } else {
    at = frameStart + (uint16_t)(PULSE_OUT_FRAME_US * TICKS_PER_US);
    current = GAP;
  }
  OCR5A = at;
  // the edges of the next match
  c = current;
  n = (c == GAP) ? 0 : c + 1;
  uint8_t k = count;
  edgeEndOut = (c != GAP) ? channels[c].out : channels[0].out;
  edgeEndKeep = (c != GAP) ? (uint8_t)~channels[c].mask : 0xFF;
  edgeStartOut = (n < k) ? channels[n].out : edgeEndOut;
  edgeStartSet = (n < k) ? channels[n].mask : 0;
}

bool PulseOut::attach(uint8_t pin, uint16_t us) {
  if (ch_ != 0xFF) {
    writeMicroseconds(us);
    return true;
  }
  if (count >= PULSE_OUT_CHANNELS) return false;
  uint8_t port = digitalPinToPort(pin);
  if (port == NOT_A_PIN) return false;
  pinMode(pin, OUTPUT);
  digitalWrite(pin, LOW);
  ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
    ch_ = count;
    channels[ch_].out = portOutputRegister(port);
    channels[ch_].mask = digitalPinToBitMask(pin);
    channels[ch_].ticks = clampTicks(us);
    count = ch_ + 1;
    if (ch_ == 0) startTimer();
  }
  return true;
}

void PulseOut::writeMicroseconds(uint16_t us) {
  if (ch_ == 0xFF) return;
  uint16_t t = clampTicks(us);
  ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { channels[ch_].ticks = t; }
}

uint16_t PulseOut::readMicroseconds() const {
  if (ch_ == 0xFF) return 0;
  uint16_t t;
  ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { t = channels[ch_].ticks; }
  return t / TICKS_PER_US;
}

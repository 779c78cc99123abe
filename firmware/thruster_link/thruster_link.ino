// thruster_link.ino — C/S Saucer thruster board (Arduino Mega), issue 7 item 2.
//
// Drives three azimuth servos (pins 3, 5, 6) and three motor ESCs (pins 9, 10, 11),
// thesis table 4.1, from framed, checksummed commands on the USB serial port (115200 8N1).
// Protocol: see firmware/README.md. Host side: console/io/thrusters.py.
// Emulated by sim/emulators/arduino.py; run as compiled in simavr by firmware/simavr_harness
// (`make -C firmware`, tests/test_firmware.py, docs/hardware.md "Firmware in the loop").
//
//   frame    = AA 55 <type> <seq> <len> <payload[len]> <chk>
//   chk      = XOR of type, seq, len and every payload byte
//   CMD  0x01  payload 12 bytes: 3 x servo angle int16 centi-degrees, 3 x ESC pulse uint16 us (LE)
//   HB   0x02  no payload
//   ACK  0x81  payload: echoed seq, status (0 ok, 1 bad length, 2 unknown type)
//   STATUS 0x82 payload: code (1 = watchdog timeout), last command seq
//
// Watchdog: no valid CMD for 500 ms -> ESCs to the neutral pulse (1500 us) and one STATUS notice.
// It runs from the first CMD on: before it the ESCs are at neutral since setup() anyway.

// Pulses: pulse_out.h (Timer5, 0.5 us steps; the Servo library's scheme, see there).
#include "pulse_out.h"

const uint8_t SERVO_PINS[3] = {3, 5, 6};
const uint8_t ESC_PINS[3]   = {9, 10, 11};

const uint8_t SYNC1 = 0xAA, SYNC2 = 0x55;
const uint8_t T_CMD = 0x01, T_HEARTBEAT = 0x02, T_ACK = 0x81, T_STATUS = 0x82;
const uint8_t ACK_OK = 0, ACK_BAD_LENGTH = 1, ACK_UNKNOWN_TYPE = 2;
const uint8_t STATUS_TIMEOUT = 1;
const uint8_t MAX_PAYLOAD = 32;

const uint16_t NEUTRAL_US = 1500;
const uint16_t PULSE_MIN_US = 1000, PULSE_MAX_US = 2000;
// Timed with micros() (4 us steps): millis() counts 1.024 ms timer-0 overflows and catches
// up by jumps, so "millis() - last >= 500" fired up to 1 ms early (499.3 ms in simavr).
const unsigned long WATCHDOG_US = 500000UL;

// Servo calibration: STILL A PLACEHOLDER (to be measured on the boat, docs/hardware.md):
// azimuth angle in [-180, 180] deg maps linearly to [SERVO_MIN_US, SERVO_MAX_US].
const int SERVO_MIN_US = 544, SERVO_MAX_US = 2400;

// Azimuth angle of a servo before the host's first CMD: the centre of the placeholder range.
const int16_t SERVO_BOOT_CDEG = 0;

PulseOut servos[3];
PulseOut escs[3];

// ---- frame decoder (one byte at a time), the host's FrameDecoder (console/io/thrusters.py)
// byte for byte: the bytes from a candidate sync on are kept; a frame with a bad checksum or
// an impossible length drops only its first byte and the search goes on from the next, so a
// good frame that a truncated or corrupted one swallowed is still found (issue #22).
const uint8_t HEADER_LEN = 5;                      // AA 55 type seq len
const uint8_t FRAME_MAX = HEADER_LEN + MAX_PAYLOAD + 1;
uint8_t rx[FRAME_MAX];
uint8_t rxLen = 0;
uint8_t fType, fSeq, fLen;
uint8_t payload[MAX_PAYLOAD];

unsigned long lastCmdUs = 0;
bool armed = false;        // watchdog runs only after a first command
uint8_t lastSeq = 0;
uint8_t txSeq = 0;         // sequence number of frames sent by the device

void sendFrame(uint8_t type, const uint8_t *data, uint8_t len) {
  uint8_t chk = type ^ txSeq ^ len;
  Serial.write(SYNC1);
  Serial.write(SYNC2);
  Serial.write(type);
  Serial.write(txSeq);
  Serial.write(len);
  for (uint8_t i = 0; i < len; i++) {
    Serial.write(data[i]);
    chk ^= data[i];
  }
  Serial.write(chk);
  txSeq++;
}

void setNeutral() {
  for (uint8_t i = 0; i < 3; i++) escs[i].writeMicroseconds(NEUTRAL_US);
}

uint16_t u16At(uint8_t i) { return (uint16_t)payload[i] | ((uint16_t)payload[i + 1] << 8); }

uint16_t servoUs(long cdeg) {
  cdeg = constrain(cdeg, -18000L, 18000L);
  return (uint16_t)map(cdeg, -18000L, 18000L, SERVO_MIN_US, SERVO_MAX_US);
}

void handleFrame() {
  uint8_t status = ACK_OK;
  if (fType == T_CMD) {
    if (fLen != 12) {
      status = ACK_BAD_LENGTH;
    } else {
      for (uint8_t i = 0; i < 3; i++) {
        servos[i].writeMicroseconds(servoUs((int16_t)u16At(2 * i)));
        uint16_t p = constrain(u16At(6 + 2 * i), PULSE_MIN_US, PULSE_MAX_US);
        escs[i].writeMicroseconds(p);
      }
      lastSeq = fSeq;
      lastCmdUs = micros();
      armed = true;
    }
  } else if (fType != T_HEARTBEAT) {
    status = ACK_UNKNOWN_TYPE;
  }
  uint8_t ack[2] = {fSeq, status};
  sendFrame(T_ACK, ack, 2);
}

void dropFront(uint8_t n) {
  memmove(rx, rx + n, rxLen - n);
  rxLen -= n;
}

void parseByte(uint8_t b) {
  rx[rxLen++] = b;                 // never full: a frame is decided by its last byte
  while (rxLen) {
    uint8_t i = 0;                 // hunt for AA 55 (a lone AA at the end may start one)
    while (i < rxLen && !(rx[i] == SYNC1 && (i + 1 == rxLen || rx[i + 1] == SYNC2))) i++;
    if (i) dropFront(i);
    if (rxLen < HEADER_LEN) return;
    uint8_t n = rx[4];
    if (n > MAX_PAYLOAD) {         // impossible length: resync one byte on
      dropFront(1);
      continue;
    }
    uint8_t total = HEADER_LEN + n + 1;
    if (rxLen < total) return;
    uint8_t chk = 0;
    for (uint8_t k = 2; k < total - 1; k++) chk ^= rx[k];
    if (chk != rx[total - 1]) {    // bad checksum: dropped, no ACK; resync one byte on
      dropFront(1);
      continue;
    }
    fType = rx[2];
    fSeq = rx[3];
    fLen = n;
    memcpy(payload, rx + HEADER_LEN, n);
    dropFront(total);
    handleFrame();
  }
}

const unsigned long READY_MS = 1000;
unsigned long lastReadyMs = 0;

void setup() {
  Serial.begin(115200);
  for (uint8_t i = 0; i < 3; i++) {
    escs[i].attach(ESC_PINS[i], NEUTRAL_US);    // ESCs arm on neutral
    servos[i].attach(SERVO_PINS[i], servoUs(SERVO_BOOT_CDEG));
  }
  delay(100);
  Serial.print("READY thruster_link v1\n");
  lastReadyMs = millis();
}

void loop() {
  while (Serial.available() > 0) parseByte((uint8_t)Serial.read());
  if (armed && micros() - lastCmdUs >= WATCHDOG_US) {
    armed = false;
    setNeutral();
    uint8_t st[2] = {STATUS_TIMEOUT, lastSeq};
    sendFrame(T_STATUS, st, 2);
  }
  // Not driven: repeat the ready line, so a host that opens the port without resetting the
  // board (a USB adapter without DTR, a reconnect) still sees one.
  if (!armed && millis() - lastReadyMs >= READY_MS) {
    Serial.print("READY thruster_link v1\n");
    lastReadyMs = millis();
  }
}

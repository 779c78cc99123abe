// thruster_link.ino — C/S Saucer thruster board (Arduino Mega), issue 7 item 2.
//
// Drives three azimuth servos (pins 3, 5, 6) and three motor ESCs (pins 9, 10, 11),
// thesis table 4.1, from framed, checksummed commands on the USB serial port (115200 8N1).
// Protocol: see firmware/README.md. Host side: console/io/thrusters.py.
// Emulated (same parser, same watchdog) by sim/emulators/arduino.py.
//
//   frame    = AA 55 <type> <seq> <len> <payload[len]> <chk>
//   chk      = XOR of type, seq, len and every payload byte
//   CMD  0x01  payload 12 bytes: 3 x servo angle int16 centi-degrees, 3 x ESC pulse uint16 us (LE)
//   HB   0x02  no payload
//   ACK  0x81  payload: echoed seq, status (0 ok, 1 bad length, 2 unknown type)
//   STATUS 0x82 payload: code (1 = watchdog timeout), last command seq
//
// Watchdog: no valid CMD for 500 ms -> ESCs to the neutral pulse (1500 us) and one STATUS notice.

#include <Servo.h>

const uint8_t SERVO_PINS[3] = {3, 5, 6};
const uint8_t ESC_PINS[3]   = {9, 10, 11};

const uint8_t SYNC1 = 0xAA, SYNC2 = 0x55;
const uint8_t T_CMD = 0x01, T_HEARTBEAT = 0x02, T_ACK = 0x81, T_STATUS = 0x82;
const uint8_t ACK_OK = 0, ACK_BAD_LENGTH = 1, ACK_UNKNOWN_TYPE = 2;
const uint8_t STATUS_TIMEOUT = 1;
const uint8_t MAX_PAYLOAD = 32;

const uint16_t NEUTRAL_US = 1500;
const uint16_t PULSE_MIN_US = 1000, PULSE_MAX_US = 2000;
const unsigned long WATCHDOG_MS = 500;

// Servo calibration (placeholder, adapt to the lab's gearing): azimuth angle in
// [-180, 180] deg maps linearly to [SERVO_MIN_US, SERVO_MAX_US].
const int SERVO_MIN_US = 544, SERVO_MAX_US = 2400;

Servo servos[3];
Servo escs[3];

// ---- parser state machine (one byte at a time)
enum State { S_SYNC1, S_SYNC2, S_TYPE, S_SEQ, S_LEN, S_PAYLOAD, S_CHK };
State state = S_SYNC1;
uint8_t fType, fSeq, fLen, fChk, fPos;
uint8_t payload[MAX_PAYLOAD];

unsigned long lastCmdMs = 0;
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

void handleFrame() {
  uint8_t status = ACK_OK;
  if (fType == T_CMD) {
    if (fLen != 12) {
      status = ACK_BAD_LENGTH;
    } else {
      for (uint8_t i = 0; i < 3; i++) {
        long cdeg = (int16_t)u16At(2 * i);
        cdeg = constrain(cdeg, -18000L, 18000L);
        long us = map(cdeg, -18000L, 18000L, SERVO_MIN_US, SERVO_MAX_US);
        servos[i].writeMicroseconds((int)us);
        uint16_t p = constrain(u16At(6 + 2 * i), PULSE_MIN_US, PULSE_MAX_US);
        escs[i].writeMicroseconds(p);
      }
      lastSeq = fSeq;
      lastCmdMs = millis();
      armed = true;
    }
  } else if (fType != T_HEARTBEAT) {
    status = ACK_UNKNOWN_TYPE;
  }
  uint8_t ack[2] = {fSeq, status};
  sendFrame(T_ACK, ack, 2);
}

void parseByte(uint8_t b) {
  switch (state) {
    case S_SYNC1:
      if (b == SYNC1) state = S_SYNC2;
      break;
    case S_SYNC2:  // AA AA 55 still syncs on the second AA
      state = (b == SYNC2) ? S_TYPE : (b == SYNC1 ? S_SYNC2 : S_SYNC1);
      break;
    case S_TYPE:
      fType = b; fChk = b; state = S_SEQ;
      break;
    case S_SEQ:
      fSeq = b; fChk ^= b; state = S_LEN;
      break;
    case S_LEN:
      fLen = b; fChk ^= b; fPos = 0;
      if (b > MAX_PAYLOAD) state = S_SYNC1;       // impossible length: resync
      else state = b ? S_PAYLOAD : S_CHK;
      break;
    case S_PAYLOAD:
      payload[fPos++] = b; fChk ^= b;
      if (fPos == fLen) state = S_CHK;
      break;
    case S_CHK:
      state = S_SYNC1;
      if (b == fChk) handleFrame();                // bad checksum: dropped, no ACK
      break;
  }
}

const unsigned long READY_MS = 1000;
unsigned long lastReadyMs = 0;

void setup() {
  Serial.begin(115200);
  for (uint8_t i = 0; i < 3; i++) {
    escs[i].attach(ESC_PINS[i]);
    escs[i].writeMicroseconds(NEUTRAL_US);      // ESCs arm on neutral
    servos[i].attach(SERVO_PINS[i]);
  }
  delay(100);
  Serial.print("READY thruster_link v1\n");
  lastReadyMs = millis();
}

void loop() {
  while (Serial.available() > 0) parseByte((uint8_t)Serial.read());
  if (armed && millis() - lastCmdMs >= WATCHDOG_MS) {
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

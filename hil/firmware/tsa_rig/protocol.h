// The serial protocol, version 1 (hil/PROTOCOL.md): COBS framing, CRC-16/CCITT,
// little-endian fields. The host's implementation is tsa_jax/hil/protocol.py.
#pragma once
#include <stdint.h>

namespace proto {

const uint8_t VERSION = 1;
const uint8_t MAX_PAYLOAD = 64;
const uint8_t MAX_ENCODED = 65;
const uint8_t HEADER = 7;  // type u8, seq u16, time_us u32
const uint8_t FIRMWARE_ID_MAX = 24;

enum Type : uint8_t {
  HELLO = 0x01, ARM = 0x02, DISARM = 0x03, COMMAND = 0x04, SAMPLE = 0x05, CONFIG = 0x06, HOME = 0x07,
  READY = 0x81, ACK = 0x82, TELEMETRY = 0x83, REFUSED = 0x84,
};

enum Status : uint16_t {
  ARMED = 1 << 0, HANDSHAKE = 1 << 1, FAULT_WATCHDOG = 1 << 2, FAULT_TWIST_HIGH = 1 << 3,
  FAULT_TWIST_LOW = 1 << 4, FAULT_CURRENT = 1 << 5, FAULT_FORCE = 1 << 6, RX_ERROR = 1 << 7,
  CONFIGURED = 1 << 8,
};
const uint16_t FAULTS = FAULT_WATCHDOG | FAULT_TWIST_HIGH | FAULT_TWIST_LOW | FAULT_CURRENT | FAULT_FORCE;

enum Result : uint8_t { OK = 0, E_STATE = 1, E_LIMIT = 2, E_LENGTH = 3, E_TYPE = 4, E_RANGE = 5 };

// CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF): crc16("123456789") == 0x29B1.
uint16_t crc16(const uint8_t *data, uint8_t n);

// COBS: returns the encoded length (no delimiter); out needs n + 1 + n / 254 bytes.
uint8_t cobs_encode(const uint8_t *in, uint8_t n, uint8_t *out);
// Returns the decoded length, or -1 when the bytes are not valid COBS.
int16_t cobs_decode(const uint8_t *in, uint8_t n, uint8_t *out, uint8_t out_max);

// Builds a payload: header, fields, then finish() appends the CRC.
class Writer {
 public:
  uint8_t buf[MAX_PAYLOAD];
  uint8_t n = 0;
  void u8(uint8_t v) { if (n < MAX_PAYLOAD) buf[n++] = v; }
  void u16(uint16_t v) { u8(v & 0xFF); u8(v >> 8); }
  void u32(uint32_t v) { u16(v & 0xFFFF); u16(v >> 16); }
  void i16(int16_t v) { u16((uint16_t)v); }
  void i32(int32_t v) { u32((uint32_t)v); }
  void text(const char *s, uint8_t max) { for (uint8_t k = 0; k < max && s[k]; k++) u8((uint8_t)s[k]); }
  void finish() { uint16_t c = crc16(buf, n); u8(c >> 8); u8(c & 0xFF); }  // CRC big-endian
};

// Reads little-endian fields from a payload's field bytes.
class Reader {
 public:
  Reader(const uint8_t *p) : p_(p) {}
  uint8_t u8() { return *p_++; }
  uint16_t u16() { uint16_t lo = u8(); return lo | ((uint16_t)u8() << 8); }
  uint32_t u32() { uint32_t lo = u16(); return lo | ((uint32_t)u16() << 16); }
  int16_t i16() { return (int16_t)u16(); }
  int32_t i32() { return (int32_t)u32(); }
 private:
  const uint8_t *p_;
};

// Field bytes of each host-to-device type, or -1 for a type the device does not take.
int8_t request_length(uint8_t type);

}  // namespace proto

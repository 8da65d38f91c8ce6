#include "protocol.h"

namespace proto {

uint16_t crc16(const uint8_t *data, uint8_t n) {
  uint16_t crc = 0xFFFF;
  for (uint8_t k = 0; k < n; k++) {
    crc ^= (uint16_t)data[k] << 8;
    for (uint8_t b = 0; b < 8; b++) crc = (crc & 0x8000) ? (uint16_t)((crc << 1) ^ 0x1021) : (uint16_t)(crc << 1);
  }
  return crc;
}

uint8_t cobs_encode(const uint8_t *in, uint8_t n, uint8_t *out) {
  uint8_t code_at = 0, len = 1, code = 1;
  for (uint8_t k = 0; k < n; k++) {
    if (in[k] == 0) {
      out[code_at] = code;
      code_at = len++;
      code = 1;
    } else {
      out[len++] = in[k];
      if (++code == 0xFF) {  // a full block; a new one only if more bytes follow
        out[code_at] = code;
        code = 1;
        if (k + 1 < n) code_at = len++;
        else return len;
      }
    }
  }
  out[code_at] = code;
  return len;
}

int16_t cobs_decode(const uint8_t *in, uint8_t n, uint8_t *out, uint8_t out_max) {
  uint8_t i = 0, o = 0;
  while (i < n) {
    uint8_t code = in[i];
    if (code == 0 || (uint16_t)i + code > n) return -1;
    for (uint8_t k = 1; k < code; k++) {
      if (in[i + k] == 0 || o >= out_max) return -1;
      out[o++] = in[i + k];
    }
    i += code;
    if (code != 0xFF && i < n) {
      if (o >= out_max) return -1;
      out[o++] = 0;
    }
  }
  return o;
}

int8_t request_length(uint8_t type) {
  switch (type) {
    case HELLO: return 1;
    case ARM: case DISARM: case SAMPLE: return 0;
    case COMMAND: return 2;
    case CONFIG: return 10;
    case HOME: return 8;
    default: return -1;
  }
}

}  // namespace proto

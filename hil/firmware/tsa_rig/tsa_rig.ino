// TSA rig firmware: the device side of hil/PROTOCOL.md on an ATmega328P.
//
// Quadrature counting of the motor and linear encoders in interrupts, 20 kHz
// PWM to the H-bridge, current and force from the ADC, and the safety rules:
// a 50 ms command watchdog, soft limits on twist (never below zero), current
// and force, each latching a fault that only ARM clears. The emulator
// (hil/emulator/device.py) follows the same rules.
//
// Written so that it compiles as plain C++ against the Arduino core (the
// Makefile does that with avr-g++); the Arduino IDE builds it as a sketch.

#include <Arduino.h>
#include <avr/interrupt.h>
#include <avr/wdt.h>
#include <util/atomic.h>

#include "config.h"
#include "protocol.h"

using namespace proto;

// --- state -------------------------------------------------------------------------

static volatile int32_t motor_counts = 0;
static volatile int32_t linear_counts = 0;
static volatile uint8_t motor_ab = 0, linear_ab = 0;

static bool handshake = false, armed = false, configured = false;
static uint16_t faults = 0;
static bool rx_error_flag = false;
static uint16_t rx_errors = 0;
static uint16_t tx_seq = 0, cmd_seq = 0;
static int16_t u_mV = 0;  // applied (PWM-quantised)
static uint32_t last_cmd_us = 0, last_check_us = 0;
static int32_t twist_max_counts = DEFAULT_TWIST_MAX_COUNTS;
static uint16_t i_max_mA = DEFAULT_I_MAX_MA;
static uint32_t f_max_mN = DEFAULT_F_MAX_MN;
static int32_t current_uA = 0, force_mN = 0;
static uint8_t over_i = 0, over_f = 0, adc_turn = 0;

static uint8_t rx_buf[MAX_ENCODED];
static uint8_t rx_len = 0;
static bool rx_overflow = false;

// --- encoders ----------------------------------------------------------------------

// (previous state << 2 | state) -> step; state = A | B << 1, forward is 0 1 3 2.
static const int8_t QDEC[16] = {0, 1, -1, 0, -1, 0, 0, 1, 1, 0, 0, -1, 0, -1, 1, 0};

static inline void motor_edge() {
  uint8_t s = (PIND >> 2) & 3;
  motor_counts += QDEC[(motor_ab << 2) | s];
  motor_ab = s;
}
ISR(INT0_vect) { motor_edge(); }
ISR(INT1_vect) { motor_edge(); }
ISR(PCINT2_vect) {
  uint8_t s = (PIND >> 4) & 3;
  linear_counts += QDEC[(linear_ab << 2) | s];
  linear_ab = s;
}

static int32_t read_counts(volatile int32_t &c) {
  int32_t v;
  ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { v = c; }
  return v;
}

// --- bridge ------------------------------------------------------------------------

static void set_output(int16_t mV) {
  int32_t u = mV;
  if (u > SUPPLY_MV) u = SUPPLY_MV;
  if (u < -SUPPLY_MV) u = -SUPPLY_MV;
  int32_t mag = u < 0 ? -u : u;
  uint16_t duty = (uint16_t)((mag * PWM_TOP + SUPPLY_MV / 2) / SUPPLY_MV);
  OCR1A = duty;
  digitalWrite(PIN_IN1, duty && u > 0 ? HIGH : LOW);
  digitalWrite(PIN_IN2, duty && u < 0 ? HIGH : LOW);
  int16_t applied = (int16_t)(((int32_t)duty * SUPPLY_MV + PWM_TOP / 2) / PWM_TOP);
  u_mV = u < 0 ? -applied : applied;
}

static void zero_output() {
  armed = false;
  set_output(0);
}

// --- frames out --------------------------------------------------------------------

static void begin(Writer &w, uint8_t type) {
  w.u8(type);
  w.u16(tx_seq++);
  w.u32(micros());
}

static void send(Writer &w) {
  w.finish();
  uint8_t enc[MAX_ENCODED + 1];
  uint8_t n = cobs_encode(w.buf, w.n, enc);
  enc[n++] = 0;
  Serial.write(enc, n);
}

static uint16_t status() {
  uint16_t s = faults;
  if (armed) s |= ARMED;
  if (handshake) s |= HANDSHAKE;
  if (rx_error_flag) s |= RX_ERROR;
  if (configured) s |= CONFIGURED;
  return s;
}

static void ack(uint8_t type, uint16_t seq, uint8_t result) {
  Writer w;
  begin(w, ACK);
  w.u8(type);
  w.u16(seq);
  w.u8(result);
  w.u16(status());
  send(w);
}

// --- limits ------------------------------------------------------------------------

// Fault bits the present readings call for; `count` advances the debounce.
static uint16_t limit_faults(bool count) {
  uint16_t f = 0;
  int32_t twist = read_counts(motor_counts);
  if (twist > twist_max_counts) f |= FAULT_TWIST_HIGH;
  if (twist < 0) f |= FAULT_TWIST_LOW;
  int32_t i_abs = current_uA < 0 ? -current_uA : current_uA;
  bool oi = i_abs > (int32_t)i_max_mA * 1000L;
  bool of = force_mN > (int32_t)f_max_mN;
  if (count) {
    over_i = oi ? (over_i < 255 ? over_i + 1 : 255) : 0;
    over_f = of ? (over_f < 255 ? over_f + 1 : 255) : 0;
    if (over_i >= LIMIT_CHECKS) f |= FAULT_CURRENT;
    if (over_f >= LIMIT_CHECKS) f |= FAULT_FORCE;
  } else {
    if (oi) f |= FAULT_CURRENT;
    if (of) f |= FAULT_FORCE;
  }
  return f;
}

// --- frames in ---------------------------------------------------------------------

static void on_frame(const uint8_t *p, uint8_t n) {
  uint8_t type = p[0];
  uint16_t seq = p[1] | ((uint16_t)p[2] << 8);
  uint8_t nf = n - HEADER - 2;
  Reader r(p + HEADER);
  int8_t want = request_length(type);
  if (want < 0) { ack(type, seq, E_TYPE); return; }
  if (nf != (uint8_t)want) { ack(type, seq, E_LENGTH); return; }

  if (type == HELLO) {
    uint8_t version = r.u8();
    zero_output();
    if (version != VERSION) {
      handshake = false;
      Writer w;
      begin(w, REFUSED);
      w.u8(VERSION);
      w.u8(version);
      send(w);
      return;
    }
    handshake = true;
    configured = false;
    Writer w;
    begin(w, READY);
    w.u8(VERSION);
    w.u16(COUNTS_PER_REV);
    w.u32(LINEAR_NM_PER_COUNT);
    w.u16((uint16_t)(CURRENT_UA_PER_LSB > 65535 ? 65535 : CURRENT_UA_PER_LSB));
    w.u16((uint16_t)FORCE_MN_PER_LSB);
    w.u16(SUPPLY_MV);
    w.u16(PWM_TOP);
    w.u16(WATCHDOG_MS);
    w.text(FIRMWARE_ID, FIRMWARE_ID_MAX);
    send(w);
    return;
  }
  if (!handshake) {
    if (type != COMMAND) ack(type, seq, E_STATE);
    return;
  }
  switch (type) {
    case COMMAND: {
      int16_t v = r.i16();
      if (armed) {
        set_output(v);
        cmd_seq = seq;
        last_cmd_us = micros();
      }
      return;
    }
    case SAMPLE: {
      Writer w;
      begin(w, TELEMETRY);
      w.i32(read_counts(motor_counts));
      w.i32(read_counts(linear_counts));
      w.i32(current_uA);
      w.i32(force_mN);
      w.i16(u_mV);
      w.u16(status());
      w.u16(cmd_seq);
      w.u16(seq);
      w.u16(rx_errors);
      send(w);
      rx_error_flag = false;
      return;
    }
    case ARM: {
      if (armed) { ack(type, seq, OK); return; }
      uint16_t now = limit_faults(false);
      if (now) {
        faults |= now;
        ack(type, seq, E_LIMIT);
        return;
      }
      faults = 0;
      over_i = over_f = 0;
      set_output(0);
      armed = true;
      last_cmd_us = micros();
      ack(type, seq, OK);
      return;
    }
    case DISARM:
      zero_output();
      ack(type, seq, OK);
      return;
    case CONFIG: {
      if (armed) { ack(type, seq, E_STATE); return; }
      int32_t tw = r.i32();
      uint16_t im = r.u16();
      uint32_t fm = r.u32();
      if (tw <= 0 || im == 0 || fm == 0) { ack(type, seq, E_RANGE); return; }
      twist_max_counts = tw;
      i_max_mA = im;
      f_max_mN = fm;
      configured = true;
      ack(type, seq, OK);
      return;
    }
    case HOME: {
      if (armed) { ack(type, seq, E_STATE); return; }
      int32_t m = r.i32(), l = r.i32();
      ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        motor_counts = m;
        linear_counts = l;
      }
      ack(type, seq, OK);
      return;
    }
  }
}

static void drop() {
  rx_errors++;
  rx_error_flag = true;
}

static void on_delimiter() {
  if (rx_overflow) {
    drop();
  } else if (rx_len > 0) {
    uint8_t p[MAX_PAYLOAD];
    int16_t n = cobs_decode(rx_buf, rx_len, p, MAX_PAYLOAD);
    if (n < HEADER + 2) {
      drop();  // not COBS, or too short
    } else {
      uint16_t crc = ((uint16_t)p[n - 2] << 8) | p[n - 1];
      if (crc16(p, n - 2) != crc) drop();
      else on_frame(p, (uint8_t)n);
    }
  }
  rx_len = 0;
  rx_overflow = false;
}

static void on_byte(uint8_t b) {
  if (b == 0) {
    on_delimiter();
  } else if (!rx_overflow) {
    if (rx_len < MAX_ENCODED) rx_buf[rx_len++] = b;
    else rx_overflow = true;
  }
}

// --- setup and loop ----------------------------------------------------------------

// Clear a watchdog reset's flag before anything else, or the watchdog stays on.
void early_wdt_off() __attribute__((naked, used, section(".init3")));
void early_wdt_off() {
  MCUSR = 0;
  wdt_disable();
}

void setup() {
  pinMode(PIN_ENC_A, INPUT);  // push-pull encoder outputs (or pull-ups on the board)
  pinMode(PIN_ENC_B, INPUT);
  pinMode(PIN_LIN_A, INPUT);
  pinMode(PIN_LIN_B, INPUT);
  pinMode(PIN_IN1, OUTPUT);
  pinMode(PIN_IN2, OUTPUT);
  pinMode(PIN_PWM, OUTPUT);
  // Timer1: fast PWM, TOP = ICR1, no prescaler, non-inverting on OC1A.
  TCCR1A = _BV(COM1A1) | _BV(WGM11);
  TCCR1B = _BV(WGM13) | _BV(WGM12) | _BV(CS10);
  ICR1 = PWM_TOP;
  set_output(0);
  motor_ab = (PIND >> 2) & 3;
  linear_ab = (PIND >> 4) & 3;
  EICRA = _BV(ISC00) | _BV(ISC10);  // INT0, INT1 on any edge
  EIMSK = _BV(INT0) | _BV(INT1);
  PCMSK2 = _BV(PCINT20) | _BV(PCINT21);
  PCICR = _BV(PCIE2);
  Serial.begin(TSA_BAUD);
  wdt_enable(WDTO_120MS);  // a hung loop resets the board: outputs default to off
}

void loop() {
  wdt_reset();
  while (Serial.available() > 0) on_byte((uint8_t)Serial.read());
  // One ADC channel per pass (a conversion takes ~110 us).
  if (adc_turn) {
    current_uA = (int32_t)(analogRead(ADC_CURRENT) - CURRENT_ZERO_ADC) * CURRENT_UA_PER_LSB;
  } else {
    force_mN = (int32_t)(analogRead(ADC_FORCE) - FORCE_ZERO_ADC) * FORCE_MN_PER_LSB;
  }
  adc_turn ^= 1;
  uint32_t now = micros();
  if (armed && (uint32_t)(now - last_cmd_us) >= (uint32_t)WATCHDOG_MS * 1000UL) {
    faults |= FAULT_WATCHDOG;
    zero_output();
  }
  if ((uint32_t)(now - last_check_us) >= 1000UL) {
    last_check_us = now;
    uint16_t f = limit_faults(true) & ~faults;
    if (f) {
      faults |= f;
      zero_output();
    }
  }
}

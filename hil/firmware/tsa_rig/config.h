// Board, wiring and calibration of the TSA rig (ATmega328P at 16 MHz, an
// Arduino Uno or Nano). Change these to match your rig; the host learns the
// scales from READY.
#pragma once

#define TSA_BAUD 1000000UL  // exact at 16 MHz with U2X (UBRR = 1)
#define FIRMWARE_ID "tsa-rig-fw/1 atmega328p"  // at most 24 characters

// Motor encoder, quadrature on INT0/INT1 (both edges: 4 counts per line).
#define PIN_ENC_A 2  // PD2
#define PIN_ENC_B 3  // PD3
// Linear encoder, quadrature on pin-change interrupts.
#define PIN_LIN_A 4  // PD4, PCINT20
#define PIN_LIN_B 5  // PD5, PCINT21
// H-bridge: PWM on OC1A, direction on two pins (IN1 high = twist, IN2 high = untwist).
#define PIN_PWM 9    // PB1, OC1A
#define PIN_IN1 7    // PD7
#define PIN_IN2 8    // PB0
// Analogue inputs.
#define ADC_CURRENT 0  // A0: Hall current sensor (ACS712-05B: 2.5 V at 0 A, 185 mV/A)
#define ADC_FORCE 1    // A1: load-cell amplifier (0 V at 0 N, 102.3 N at 5 V)

#define PWM_TOP 799  // Timer1 fast PWM, ICR1 top: 16 MHz / 800 = 20 kHz
#define SUPPLY_MV 12000

// Scales reported in READY.
#define COUNTS_PER_REV 1216        // 64 counts per motor revolution x 19:1 gearbox
#define LINEAR_NM_PER_COUNT 40000  // 0.04 mm per count
#define CURRENT_ZERO_ADC 512
#define CURRENT_UA_PER_LSB 26393L  // (5 V / 1024) / 0.185 V/A
#define FORCE_ZERO_ADC 0
#define FORCE_MN_PER_LSB 100L      // 102.3 N over 1023 steps

// Safety.
#define WATCHDOG_MS 50
#define LIMIT_CHECKS 3  // consecutive 1 ms checks over the current or force limit
#define DEFAULT_TWIST_MAX_COUNTS (40L * COUNTS_PER_REV)
#define DEFAULT_I_MAX_MA 2000
#define DEFAULT_F_MAX_MN 100000UL

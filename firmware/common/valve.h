// Valves: one 3/2 solenoid valve per compartment (energised: supply to the compartment;
// de-energised: compartment vented), PWM at 100 Hz.
//
// PWM: Timer1 counts at F_CPU/8 = 2 MHz up to TOP = 19999 (10 ms). At TOP the overflow
// interrupt opens every valve with a non-zero duty; compare A/B/C close valves 0/1/2 after
// duty x 20 ticks (0.5 us resolution; a duty of 1000 per mille never matches, so the valve
// stays open). Valves 3/4/5 (VALVE_COUNT > 3, two or three segments) run the same way on
// Timer3, which has its own 10 ms period. The valve pins are ordinary digital pins, so any
// pin will do.
//
// Safety: every compartment is vented at boot; duties are clamped to VALVE_MAX_DUTY; if no
// valid P command came for 200 ms, every compartment is vented (once) and a T line is sent.
#pragma once

#include <util/atomic.h>

#include "line.h"

#ifndef VALVE_COUNT
#define VALVE_COUNT 2  // compartments: 2 a segment (A1, B1, A2, B2, ... in the host's order)
#endif
#ifndef VALVE_PIN_A
#define VALVE_PIN_A 2
#endif
#ifndef VALVE_PIN_B
#define VALVE_PIN_B 3
#endif
#ifndef VALVE_PIN_C
#define VALVE_PIN_C 4
#endif
#ifndef VALVE_PIN_D
#define VALVE_PIN_D 5
#endif
#ifndef VALVE_PIN_E
#define VALVE_PIN_E 6
#endif
#ifndef VALVE_PIN_F
#define VALVE_PIN_F 7
#endif
#ifndef VALVE_MAX_DUTY
#define VALVE_MAX_DUTY 900  // per mille of the PWM period
#endif
#define VALVE_WATCHDOG_US 200000UL
#define PWM_TICKS 20000U  // Timer1 (and Timer3) ticks per 10 ms period

static_assert(F_CPU == 16000000UL, "PWM_TICKS assumes a 16 MHz clock");
static_assert(VALVE_MAX_DUTY >= 0 && VALVE_MAX_DUTY <= 1000, "VALVE_MAX_DUTY is per mille");
static_assert(VALVE_COUNT >= 1 && VALVE_COUNT <= 6,
              "1 to 6 valves (three compare units on each of Timer1 and Timer3)");
#if VALVE_COUNT > 2 && !defined(OCR1C)
#error "more than 2 valves need Timer1's compare unit C and Timer3: build for the Mega 2560"
#endif

static const uint8_t valve_pin[6] = {VALVE_PIN_A, VALVE_PIN_B, VALVE_PIN_C,
                                     VALVE_PIN_D, VALVE_PIN_E, VALVE_PIN_F};
static volatile uint8_t *valve_port[VALVE_COUNT];
static uint8_t valve_mask[VALVE_COUNT];
static volatile uint8_t valve_on;         // bit i: open valve i at the start of each period
static volatile uint16_t valve_ticks[VALVE_COUNT];  // on-time per period, timer ticks
static uint16_t valve_duty[VALVE_COUNT];  // applied, per mille
static bool valve_armed;                  // a P came and the watchdog has not fired since
static uint32_t valve_last_us;            // when the last valid P came
static uint16_t valve_trips;

// Start of a period of the timer driving valves first..last-1 (its counter reads now). If
// another interrupt delayed this one past a valve's closing time, its compare interrupt
// (higher priority) has already run: leave that valve closed this period.
static inline void valve_open(uint8_t first, uint8_t last, uint16_t now) {
  for (uint8_t i = first; i < last; i++) {
    if ((valve_on & (1 << i)) && now < valve_ticks[i]) *valve_port[i] |= valve_mask[i];
  }
}
static inline void valve_close(uint8_t i) { *valve_port[i] &= ~valve_mask[i]; }

ISR(TIMER1_OVF_vect) { valve_open(0, VALVE_COUNT < 3 ? VALVE_COUNT : 3, TCNT1); }
ISR(TIMER1_COMPA_vect) { valve_close(0); }
#if VALVE_COUNT > 1
ISR(TIMER1_COMPB_vect) { valve_close(1); }
#endif
#if VALVE_COUNT > 2
ISR(TIMER1_COMPC_vect) { valve_close(2); }
#endif
#if VALVE_COUNT > 3
ISR(TIMER3_OVF_vect) { valve_open(3, VALVE_COUNT, TCNT3); }
ISR(TIMER3_COMPA_vect) { valve_close(3); }
#endif
#if VALVE_COUNT > 4
ISR(TIMER3_COMPB_vect) { valve_close(4); }
#endif
#if VALVE_COUNT > 5
ISR(TIMER3_COMPC_vect) { valve_close(5); }
#endif

// The compare register that closes valve i.
static volatile uint16_t *valve_ocr(uint8_t i) {
  switch (i) {
#if VALVE_COUNT > 1
    case 1: return &OCR1B;
#endif
#if VALVE_COUNT > 2
    case 2: return &OCR1C;
#endif
#if VALVE_COUNT > 3
    case 3: return &OCR3A;
#endif
#if VALVE_COUNT > 4
    case 4: return &OCR3B;
#endif
#if VALVE_COUNT > 5
    case 5: return &OCR3C;
#endif
    default: return &OCR1A;
  }
}

// Applies a duty (per mille, already clamped). Zero closes the valve at once.
static void valve_apply(uint8_t i, uint16_t permille) {
  valve_duty[i] = permille;
  uint16_t ticks = permille * (PWM_TICKS / 1000);
  ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
    *valve_ocr(i) = ticks;
    valve_ticks[i] = ticks;
    if (permille > 0) {
      valve_on |= 1 << i;
    } else {
      valve_on &= ~(1 << i);
      *valve_port[i] &= ~valve_mask[i];
    }
  }
}

static void valve_vent() {
  for (uint8_t i = 0; i < VALVE_COUNT; i++) valve_apply(i, 0);
}

// Vents first, then starts the PWM timer.
static void valve_setup() {
  for (uint8_t i = 0; i < VALVE_COUNT; i++) {
    digitalWrite(valve_pin[i], LOW);
    pinMode(valve_pin[i], OUTPUT);
    valve_port[i] = portOutputRegister(digitalPinToPort(valve_pin[i]));
    valve_mask[i] = digitalPinToBitMask(valve_pin[i]);
  }
  TCCR1B = 0;  // stop Timer1 while setting it up
  TCCR1A = _BV(WGM11);  // mode 14: fast PWM, TOP = ICR1; compare outputs disconnected
  TCNT1 = 0;
  ICR1 = PWM_TICKS - 1;
#if VALVE_COUNT > 3
  TCCR3B = 0;  // Timer3 the same way, for valves 3, 4, 5
  TCCR3A = _BV(WGM31);
  TCNT3 = 0;
  ICR3 = PWM_TICKS - 1;
#endif
  valve_vent();
  TIMSK1 = _BV(TOIE1) | _BV(OCIE1A)
#if VALVE_COUNT > 1
           | _BV(OCIE1B)
#endif
#if VALVE_COUNT > 2
           | _BV(OCIE1C)
#endif
      ;
  TCCR1B = _BV(WGM13) | _BV(WGM12) | _BV(CS11);  // clock / 8
#if VALVE_COUNT > 3
  TIMSK3 = _BV(TOIE3) | _BV(OCIE3A)
#if VALVE_COUNT > 4
           | _BV(OCIE3B)
#endif
#if VALVE_COUNT > 5
           | _BV(OCIE3C)
#endif
      ;
  TCCR3B = _BV(WGM33) | _BV(WGM32) | _BV(CS31);
#endif
}

static void valve_identity() {
  out_begin('V');
  out_text("VALVE");
  out_hex(PROTOCOL_VERSION, 2);
  out_text(FIRMWARE_VERSION);
  out_hex(VALVE_COUNT, 2);
  out_hex(VALVE_MAX_DUTY, 3);
  out_end();
}

// The watchdog: vents once, 200 ms after the last valid P.
static void valve_poll(uint32_t now) {
  if (!valve_armed || now - valve_last_us < VALVE_WATCHDOG_US) return;
  valve_armed = false;
  valve_vent();
  out_begin('T');
  out_hex(++valve_trips, 4);
  out_end();
}

// Handles P in in_buf:  $P,<tag:4>,<duty:3> x VALVE_COUNT  (per mille); false for other types.
static bool valve_command(uint32_t now) {
  if (in_buf[0] != 'P') return false;
  uint32_t tag, duty[VALVE_COUNT];
  fields_begin();
  bool ok = field_hex(4, &tag);
  for (uint8_t i = 0; i < VALVE_COUNT; i++) ok = ok && field_hex(3, &duty[i]) && duty[i] <= 1000;
  if (!ok || !fields_end()) {
    send_nak('P', "ARGS");
    return true;
  }
  out_begin('A');
  out_hex(tag, 4);
  for (uint8_t i = 0; i < VALVE_COUNT; i++) {
    valve_apply(i, duty[i] < VALVE_MAX_DUTY ? duty[i] : VALVE_MAX_DUTY);
    out_hex(valve_duty[i], 3);
  }
  out_end();
  valve_armed = true;
  valve_last_us = now;
  return true;
}

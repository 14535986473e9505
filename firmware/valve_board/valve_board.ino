// skinlearn valve board (Arduino Mega 2560 on the fluidic control board): PWM at 100 Hz on
// the valves of compartments A and B (VALVE_COUNT of them: 2 a segment), commanded over 115200 baud ASCII lines with checksums,
// each command acknowledged with the duties applied. See docs/protocol.md.
//
// It protects the robot on its own: vents at boot, clamps duties to VALVE_MAX_DUTY, and
// vents 200 ms after the last valid command.
//
// Build options: make VALVE_MAX_DUTY=900 VALVE_COUNT=2 VALVE_PIN_A=2 VALVE_PIN_B=3 (and
// VALVE_PIN_C ... VALVE_PIN_F for more valves);
// make COMBINED=1 (-DSKINLEARN_COMBINED) also streams the skins from A0, A1 (one board doing
// both). Run make clean after changing options.

#include "line.h"
#include "valve.h"
#ifdef SKINLEARN_COMBINED
#include "skin.h"
#endif

void setup() {
  valve_setup();  // vent before anything else
  Serial.begin(LINE_BAUD);
#ifdef SKINLEARN_COMBINED
  skin_setup();
  skin_identity();
#endif
  valve_identity();  // announces the (re)boot: every compartment is vented
}

static void identify() {
#ifdef SKINLEARN_COMBINED
  skin_identity();
#endif
  valve_identity();
}

void loop() {
  uint32_t now = micros();
  valve_poll(now);
  if (line_poll()) {
    if (in_buf[0] == 'I') {
      fields_begin();
      if (fields_end()) identify();
      else send_nak('I', "ARGS");
    } else if (!valve_command(now)
#ifdef SKINLEARN_COMBINED
               && !skin_command(now)
#endif
    ) {
      send_nak(in_buf[0], "TYPE");
    }
  }
#ifdef SKINLEARN_COMBINED
  skin_poll(now);
#endif
}

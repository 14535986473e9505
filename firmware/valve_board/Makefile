# skinlearn valve board: Arduino Mega 2560. `make` builds
# build-mega-atmega2560/valve_board.elf; `make COMBINED=1` builds the board doing both
# (skins and valves, -DSKINLEARN_COMBINED) into build-mega-atmega2560-combined/.
# `make upload MONITOR_PORT=/dev/ttyACM0` flashes it. Options (run `make clean` after
# changing): VALVE_MAX_DUTY (per mille, default 900), VALVE_COUNT (compartments, 1-6, default
# 2; 4 for two segments), VALVE_PIN_A ... VALVE_PIN_F (default 2 ... 7), and with COMBINED=1
# also SKIN_CHANNELS, SKIN_RATE_HZ.
BOARD_TAG    = mega
BOARD_SUB    = atmega2560
TARGET       = valve_board
ARDUINO_DIR  = /usr/share/arduino
CXXFLAGS_STD = -std=gnu++11
CPPFLAGS    += -DDECIMAL_DIG=17 -I$(CURDIR)/../common
ifeq ($(COMBINED),1)
CPPFLAGS    += -DSKINLEARN_COMBINED
OBJDIR      ?= build-$(BOARD_TAG)-$(BOARD_SUB)-combined
endif
define pass_option
ifdef $(1)
CPPFLAGS    += -D$(1)=$$($(1))
endif
endef
$(foreach v,VALVE_MAX_DUTY VALVE_COUNT VALVE_PIN_A VALVE_PIN_B VALVE_PIN_C VALVE_PIN_D VALVE_PIN_E VALVE_PIN_F SKIN_CHANNELS SKIN_RATE_HZ,$(eval $(call pass_option,$(v))))
include /usr/share/arduino/Arduino.mk

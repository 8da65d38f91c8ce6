# Build the rig firmware with avr-gcc against the Arduino AVR core (Debian:
# gcc-avr avr-libc arduino-core-avr). `make` -> build/tsa_rig.elf and .hex.
MCU ?= atmega328p
F_CPU ?= 16000000L
ARDUINO_DIR ?= /usr/share/arduino/hardware/arduino/avr
CORE := $(ARDUINO_DIR)/cores/arduino
VARIANT := $(ARDUINO_DIR)/variants/standard
BUILD ?= build
CC := avr-gcc
CXX := avr-g++
OBJCOPY := avr-objcopy
SIZE := avr-size

DEFS := -mmcu=$(MCU) -DF_CPU=$(F_CPU) -DARDUINO=10807 -DARDUINO_AVR_UNO -DARDUINO_ARCH_AVR \
        -DSERIAL_RX_BUFFER_SIZE=128
INCS := -I$(CORE) -I$(VARIANT) -Itsa_rig
COMMON := -Os -Wall -ffunction-sections -fdata-sections $(DEFS) $(INCS)
CFLAGS := $(COMMON) -std=gnu11
CXXFLAGS := $(COMMON) -std=gnu++11 -fno-exceptions -fno-threadsafe-statics -fpermissive -Wno-error=narrowing
LDFLAGS := -mmcu=$(MCU) -Os -Wl,--gc-sections

CORE_C := $(wildcard $(CORE)/*.c)
# WString.cpp does not build with Debian's avr-gcc 5 (no DECIMAL_DIG); the sketch uses no String.
CORE_CPP := $(filter-out $(CORE)/WString.cpp,$(wildcard $(CORE)/*.cpp))
CORE_S := $(wildcard $(CORE)/*.S)
CORE_OBJ := $(patsubst $(CORE)/%,$(BUILD)/core/%.o,$(CORE_C) $(CORE_CPP) $(CORE_S))
APP_OBJ := $(BUILD)/tsa_rig.ino.o $(BUILD)/protocol.cpp.o
HEADERS := tsa_rig/config.h tsa_rig/protocol.h

.PHONY: all clean check-toolchain size

all: check-toolchain $(BUILD)/tsa_rig.hex size

check-toolchain:
	@command -v $(CXX) >/dev/null 2>&1 || { echo "make firmware: avr-g++ not found; install gcc-avr avr-libc arduino-core-avr" >&2; exit 2; }
	@test -f $(CORE)/Arduino.h || { echo "make firmware: Arduino core not found in $(CORE); install arduino-core-avr" >&2; exit 2; }

$(BUILD)/core/%.c.o: $(CORE)/%.c
	@mkdir -p $(dir $@)
	$(CC) $(CFLAGS) -c $< -o $@

$(BUILD)/core/%.cpp.o: $(CORE)/%.cpp
	@mkdir -p $(dir $@)
	$(CXX) $(CXXFLAGS) -c $< -o $@

$(BUILD)/core/%.S.o: $(CORE)/%.S
	@mkdir -p $(dir $@)
	$(CC) $(DEFS) $(INCS) -x assembler-with-cpp -c $< -o $@

$(BUILD)/core.a: $(CORE_OBJ)
	avr-ar rcs $@ $^

$(BUILD)/tsa_rig.ino.o: tsa_rig/tsa_rig.ino $(HEADERS)
	@mkdir -p $(BUILD)
	$(CXX) $(CXXFLAGS) -x c++ -c $< -o $@

$(BUILD)/protocol.cpp.o: tsa_rig/protocol.cpp $(HEADERS)
	@mkdir -p $(BUILD)
	$(CXX) $(CXXFLAGS) -c $< -o $@

$(BUILD)/tsa_rig.elf: $(APP_OBJ) $(BUILD)/core.a
	$(CC) $(LDFLAGS) -o $@ $(APP_OBJ) $(BUILD)/core.a -lm

$(BUILD)/tsa_rig.hex: $(BUILD)/tsa_rig.elf
	$(OBJCOPY) -O ihex -R .eeprom $< $@

size: $(BUILD)/tsa_rig.elf
	@$(SIZE) $<

clean:
	rm -rf $(BUILD)

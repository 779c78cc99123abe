# Firmware build (issue #22): the thruster_link sketch for the Arduino Mega 2560 (16 MHz)
# with Debian's AVR toolchain and Arduino core, and the simavr harness that runs it.
#
#   make -C firmware              build/thruster_link.{elf,hex} and build/simavr_harness
#   make -C firmware flash PORT=/dev/ttyACM0     flash the same image (avrdude, see README)
#   make -C firmware clean
#
# Debian 12 packages: gcc-avr avr-libc arduino-core-avr (the image), simavr libsimavr-dev
# libsimavrparts1 (the harness), avrdude (flashing only). The sketch and pulse_out are
# compiled with -Wall -Wextra -Werror; the Arduino core with -Wall -Werror (its own
# -Wextra noise is not ours to fix). Output goes to firmware/build/ (git-ignored).

# no built-in rules: the core's header "new" is in the dependency files, and make's
# "%: %.cpp" would otherwise try to build it from new.cpp (with -B)
MAKEFLAGS += --no-builtin-rules
.SUFFIXES:

ARDUINO_AVR ?= /usr/share/arduino/hardware/arduino/avr
CORE        := $(ARDUINO_AVR)/cores/arduino
VARIANT     := $(ARDUINO_AVR)/variants/mega
SKETCH      := thruster_link
SKETCH_DIR  := $(CURDIR)/$(SKETCH)
BUILD       := $(CURDIR)/build
MCU         := atmega2560
F_CPU       := 16000000L
PORT        ?= /dev/ttyACM0

AVR_CC  := avr-gcc
AVR_CXX := avr-g++
AVR_AR  := avr-gcc-ar
OBJCOPY := avr-objcopy
SIZE    := avr-size

# platform.txt of the core (compiler.*.flags), for the board "mega", cpu atmega2560
DEFS     := -mmcu=$(MCU) -DF_CPU=$(F_CPU) -DARDUINO=10807 -DARDUINO_AVR_MEGA2560 -DARDUINO_ARCH_AVR
INCS     := -I$(CORE) -I$(VARIANT)
CFLAGS   := -c -g -Os -std=gnu11 -ffunction-sections -fdata-sections -MMD -flto -fno-fat-lto-objects
CXXFLAGS := -c -g -Os -std=gnu++11 -fpermissive -fno-exceptions -ffunction-sections \
            -fdata-sections -fno-threadsafe-statics -MMD -flto
SFLAGS   := -c -g -x assembler-with-cpp -flto -MMD
LDFLAGS  := -Os -g -flto -fuse-linker-plugin -Wl,--gc-sections -mmcu=$(MCU)
OURS_WARN := -Wall -Wextra -Werror
CORE_WARN := -Wall -Werror
# gcc-avr 5.4's <float.h> defines DECIMAL_DIG for C99 only, not for C++11; the core's
# WString.cpp (1.8.7, written for avr-gcc 7) needs it. Same value gcc gives C.
CORE_CXX_COMPAT := -DDECIMAL_DIG=__DECIMAL_DIG__

CORE_SRC := $(wildcard $(CORE)/*.c $(CORE)/*.cpp $(CORE)/*.S)
CORE_OBJ := $(patsubst $(CORE)/%,$(BUILD)/core/%.o,$(CORE_SRC))
SK_SRC   := $(wildcard $(SKETCH_DIR)/*.cpp)
SK_OBJ   := $(BUILD)/sketch/$(SKETCH).ino.cpp.o $(patsubst $(SKETCH_DIR)/%,$(BUILD)/sketch/%.o,$(SK_SRC))

HARNESS_CFLAGS := -O2 -g -Wall -Wextra -Werror -std=gnu11 $(shell pkg-config --cflags simavr 2>/dev/null || echo -I/usr/include/simavr)
HARNESS_LIBS   := $(shell pkg-config --libs simavr 2>/dev/null || echo -lsimavr)

.PHONY: all image harness flash clean check-tools
all: image harness
image: $(BUILD)/$(SKETCH).hex
harness: $(BUILD)/simavr_harness

check-tools:
	@command -v $(AVR_CXX) >/dev/null || { echo "firmware: avr-g++ missing (apt-get install gcc-avr avr-libc)" >&2; exit 1; }
	@test -f $(CORE)/Arduino.h || { echo "firmware: Arduino core missing at $(CORE) (apt-get install arduino-core-avr)" >&2; exit 1; }

$(BUILD)/core/%.c.o: $(CORE)/%.c | check-tools
	@mkdir -p $(@D)
	$(AVR_CC) $(CFLAGS) $(CORE_WARN) $(DEFS) $(INCS) $< -o $@

$(BUILD)/core/%.cpp.o: $(CORE)/%.cpp | check-tools
	@mkdir -p $(@D)
	$(AVR_CXX) $(CXXFLAGS) $(CORE_WARN) $(CORE_CXX_COMPAT) $(DEFS) $(INCS) $< -o $@

$(BUILD)/core/%.S.o: $(CORE)/%.S | check-tools
	@mkdir -p $(@D)
	$(AVR_CC) $(SFLAGS) $(DEFS) $(INCS) $< -o $@

$(BUILD)/core.a: $(CORE_OBJ)
	@rm -f $@
	$(AVR_AR) rcs $@ $^

# The Arduino builder's sketch step: Arduino.h first, line numbers kept for diagnostics
# (the sketch defines every function before its first use, so no prototypes are needed).
$(BUILD)/sketch/$(SKETCH).ino.cpp: $(SKETCH_DIR)/$(SKETCH).ino
	@mkdir -p $(@D)
	{ echo '#include <Arduino.h>'; echo '#line 1 "$<"'; cat $<; } > $@

$(BUILD)/sketch/$(SKETCH).ino.cpp.o: $(BUILD)/sketch/$(SKETCH).ino.cpp | check-tools
	$(AVR_CXX) $(CXXFLAGS) $(OURS_WARN) $(DEFS) $(INCS) -I$(SKETCH_DIR) $< -o $@

$(BUILD)/sketch/%.cpp.o: $(SKETCH_DIR)/%.cpp | check-tools
	@mkdir -p $(@D)
	$(AVR_CXX) $(CXXFLAGS) $(OURS_WARN) $(DEFS) $(INCS) -I$(SKETCH_DIR) $< -o $@

$(BUILD)/$(SKETCH).elf: $(SK_OBJ) $(BUILD)/core.a
	$(AVR_CC) $(LDFLAGS) $(OURS_WARN) -o $@ $(SK_OBJ) $(BUILD)/core.a -L$(BUILD) -lm
	$(SIZE) -C --mcu=$(MCU) $@ 2>/dev/null || $(SIZE) $@

$(BUILD)/$(SKETCH).hex: $(BUILD)/$(SKETCH).elf
	$(OBJCOPY) -O ihex -R .eeprom $< $@

$(BUILD)/simavr_harness: $(CURDIR)/simavr_harness/harness.c
	@test -f /usr/include/simavr/sim_avr.h || { echo "firmware: simavr headers missing (apt-get install simavr libsimavr-dev libsimavrparts1)" >&2; exit 1; }
	@mkdir -p $(@D)
	cc $(HARNESS_CFLAGS) $< -o $@ $(HARNESS_LIBS)

# The Mega's stk500v2 bootloader ("wiring" protocol, 115200 baud; opening the port resets
# the board into it). -D: no chip erase (the bootloader does the page erases).
flash: $(BUILD)/$(SKETCH).hex
	avrdude -p $(MCU) -c wiring -P $(PORT) -b 115200 -D -U flash:w:$<:i

clean:
	rm -rf $(BUILD)

-include $(wildcard $(BUILD)/core/*.d $(BUILD)/sketch/*.d)

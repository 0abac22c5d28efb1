# Host build and test of the firmware's protocol unit (only g++ needed; CI runs this):
#   make -C firmware test
# Building and flashing the Mega (docs/hardware.md), either with arduino-cli:
#   make -C firmware upload PORT=/dev/ttyACM0
# or with Debian's toolchain (apt install gcc-avr avr-libc arduino-core-avr avrdude):
#   make -C firmware hex flash PORT=/dev/ttyACM0

CXX ?= g++
WARN := -Wall -Wextra -Werror -pedantic -Wshadow -Wconversion
# Sanitizers turn an out-of-bounds write or undefined shift on the host into a test failure.
SANITIZE ?= -fsanitize=address,undefined -fno-sanitize-recover=all
BUILD := build
PORT ?= /dev/ttyACM0
FQBN := arduino:avr:mega:cpu=atmega2560
ARDUINO_AVR ?= /usr/share/arduino/hardware/arduino/avr

.PHONY: test clean compile upload hex flash

test: $(BUILD)/test_protocol
	./$(BUILD)/test_protocol test/vectors.txt

# The unit is C++11, like the AVR toolchain the Arduino IDE ships.
$(BUILD)/protocol.o: srdac/src/protocol.cpp srdac/src/protocol.h | $(BUILD)
	$(CXX) -std=c++11 $(WARN) $(SANITIZE) -g -O1 -c $< -o $@

$(BUILD)/test_protocol: test/test_protocol.cpp $(BUILD)/protocol.o srdac/src/protocol.h | $(BUILD)
	$(CXX) -std=c++17 $(WARN) $(SANITIZE) -g -O1 test/test_protocol.cpp $(BUILD)/protocol.o -o $@

$(BUILD):
	mkdir -p $@

# --- arduino-cli ---
compile:
	arduino-cli compile --fqbn $(FQBN) srdac

upload: compile
	arduino-cli upload --fqbn $(FQBN) --port $(PORT) srdac

# --- avr-gcc + Debian's Arduino core: the same build the IDE does, by hand ---
AVR_DEFS := -mmcu=atmega2560 -DF_CPU=16000000L -DARDUINO=10807 -DARDUINO_AVR_MEGA2560 -DARDUINO_ARCH_AVR
AVR_INC := -I$(ARDUINO_AVR)/cores/arduino -I$(ARDUINO_AVR)/variants/mega -I$(ARDUINO_AVR)/libraries/SPI/src
AVR_OPT := -Os -ffunction-sections -fdata-sections
# Debian's gcc-avr 5.4 defines DECIMAL_DIG for C99 only; the 1.8 core's WString.cpp needs it in C++.
AVR_CXX := avr-g++ $(AVR_DEFS) $(AVR_INC) $(AVR_OPT) -std=gnu++11 -fno-exceptions -fno-threadsafe-statics \
	-DDECIMAL_DIG=__DECIMAL_DIG__
AVR_CC := avr-gcc $(AVR_DEFS) $(AVR_INC) $(AVR_OPT) -std=gnu11
AVR_OUT := $(BUILD)/avr

hex: $(AVR_OUT)/srdac.hex

$(AVR_OUT)/srdac.hex: srdac/srdac.ino srdac/src/protocol.cpp srdac/src/protocol.h
	@test -d $(ARDUINO_AVR)/cores/arduino || { echo "no Arduino core at $(ARDUINO_AVR) (set ARDUINO_AVR)"; exit 1; }
	rm -rf $(AVR_OUT) && mkdir -p $(AVR_OUT)/core
	printf '#include <Arduino.h>\n#include "%s/srdac/srdac.ino"\n' "$(CURDIR)" > $(AVR_OUT)/sketch.cpp
	$(AVR_CXX) -Wall -Wextra -Werror -c $(AVR_OUT)/sketch.cpp -o $(AVR_OUT)/sketch.o
	$(AVR_CXX) -Wall -Wextra -Werror -c srdac/src/protocol.cpp -o $(AVR_OUT)/protocol.o
	$(AVR_CXX) -c $(ARDUINO_AVR)/libraries/SPI/src/SPI.cpp -o $(AVR_OUT)/SPI.o
	for f in $(ARDUINO_AVR)/cores/arduino/*.cpp; do $(AVR_CXX) -c $$f -o $(AVR_OUT)/core/$$(basename $$f).o || exit 1; done
	for f in $(ARDUINO_AVR)/cores/arduino/*.c; do $(AVR_CC) -c $$f -o $(AVR_OUT)/core/$$(basename $$f).o || exit 1; done
	for f in $(ARDUINO_AVR)/cores/arduino/*.S; do avr-gcc $(AVR_DEFS) $(AVR_INC) -x assembler-with-cpp -c $$f -o $(AVR_OUT)/core/$$(basename $$f).o || exit 1; done
	avr-gcc -mmcu=atmega2560 -Os -Wl,--gc-sections $(AVR_OUT)/*.o $(AVR_OUT)/core/*.o -o $(AVR_OUT)/srdac.elf -lm
	avr-objcopy -O ihex -R .eeprom $(AVR_OUT)/srdac.elf $@
	avr-size $(AVR_OUT)/srdac.elf

flash: $(AVR_OUT)/srdac.hex
	avrdude -p atmega2560 -c wiring -P $(PORT) -b 115200 -D -U flash:w:$<:i

clean:
	rm -rf $(BUILD)

# Servo board firmware (ATmega328P, bare avr-libc) and its host builds.
#   make              firmware .elf/.hex, prints flash and RAM use
#   make host         host shared library, C unit tests (ASan/UBSan), simavr host program
#   make check        run the C unit tests
#   make upload PORT=/dev/ttyUSB0 [BAUD=57600 for the old bootloader]
#   make upload HEX_FILE=servo_fw-X.Y.Z.hex   flash a built/released .hex: needs avrdude only
#                                              (e.g. on the Jetson, no AVR toolchain)
# Everything goes to build/; the version string comes from VERSION only.
VERSION := $(shell cat VERSION)
BUILD := build
MCU := atmega328p
F_CPU := 16000000L
PORT ?= /dev/ttyUSB0
BAUD ?= 115200
USE_WDT ?= 1
SERVO_FRAME_US ?= 10000
PYTHON ?= python3
FLASH_BYTES := 30720
RAM_BYTES := 2048

CORE_SRC := core/crc16.c core/cobs.c core/proto.c core/servo_core.c
CORE_HDR := $(wildcard core/*.h)
DEFS := -DFW_VERSION='"$(VERSION)"'
DEPS := VERSION Makefile $(CORE_HDR)

AVR_CFLAGS := -mmcu=$(MCU) -DF_CPU=$(F_CPU) -DUSE_WDT=$(USE_WDT) -DSERVO_FRAME_US=$(SERVO_FRAME_US)u $(DEFS) -Os -std=gnu11 -Wall -Wextra \
	-ffunction-sections -fdata-sections -flto -fno-fat-lto-objects
AVR_LDFLAGS := -mmcu=$(MCU) -Os -flto -fuse-linker-plugin -Wl,--gc-sections
AVR_OBJ := $(patsubst %.c,$(BUILD)/avr/%.o,$(CORE_SRC) avr/main.c)
ELF := $(BUILD)/servo_fw.elf
HEX := $(BUILD)/servo_fw.hex

HOST_CFLAGS := -std=gnu11 -Wall -Wextra -Werror -O2 -g $(DEFS)
SAN := -fsanitize=address,undefined -fno-omit-frame-pointer -fno-sanitize-recover=all
LIB := $(BUILD)/host/libservo_core.so
TEST := $(BUILD)/host/test_core
VECTORS_H := $(BUILD)/host/test_vectors.h
SIMAVR_SRC := ../sim/servo_board/simavr_host.c
SIMAVR_HOST := $(BUILD)/host/servo_simavr_host
HAVE_SIMAVR := $(wildcard /usr/include/simavr/sim_avr.h)
HOST_TARGETS := $(LIB) $(TEST) $(if $(HAVE_SIMAVR),$(SIMAVR_HOST))

.PHONY: all host check size upload clean
all: $(HEX) size

host: $(HOST_TARGETS)
ifeq ($(HAVE_SIMAVR),)
	@echo "firmware_servo: simavr headers not found, simavr host program not built"
endif

check: $(TEST)
	$(TEST)

$(BUILD)/avr/%.o: %.c $(DEPS)
	@mkdir -p $(dir $@)
	avr-gcc $(AVR_CFLAGS) -c $< -o $@

$(ELF): $(AVR_OBJ)
	avr-gcc $(AVR_LDFLAGS) $^ -o $@

$(HEX): $(ELF)
	avr-objcopy -O ihex -R .eeprom $< $@

size: $(ELF)
	@avr-size --format=berkeley $(ELF) | awk 'NR==2 { f=$$1+$$2; r=$$2+$$3; \
	  printf "servo_fw $(VERSION): flash %d B of $(FLASH_BYTES) (%.1f %%), RAM %d B of $(RAM_BYTES) (%.1f %%) static\n", \
	  f, 100*f/$(FLASH_BYTES), r, 100*r/$(RAM_BYTES) }'

$(LIB): $(CORE_SRC) host/servo_host_lib.c $(DEPS)
	@mkdir -p $(dir $@)
	gcc $(HOST_CFLAGS) -fPIC -shared -fvisibility=default $(CORE_SRC) host/servo_host_lib.c -o $@

$(VECTORS_H): test_vectors.json tools/vectors_to_c.py
	@mkdir -p $(dir $@)
	$(PYTHON) tools/vectors_to_c.py $< $@

$(TEST): $(CORE_SRC) tests/test_core.c $(VECTORS_H) $(DEPS)
	gcc $(HOST_CFLAGS) $(SAN) -I$(BUILD)/host $(CORE_SRC) tests/test_core.c -o $@

$(SIMAVR_HOST): $(SIMAVR_SRC) Makefile
	@mkdir -p $(dir $@)
	gcc -std=gnu11 -Wall -Wextra -O2 -I/usr/include/simavr -I/usr/include/simavr/parts $< \
	  -lsimavr -lpthread -lutil -o $@

HEX_FILE ?=
upload: $(if $(HEX_FILE),,$(HEX))
	@command -v avrdude >/dev/null || { echo "upload: avrdude not found (apt-get install avrdude)" >&2; exit 2; }
	@test -f "$(or $(HEX_FILE),$(HEX))" || { echo "upload: no such file $(or $(HEX_FILE),$(HEX))" >&2; exit 2; }
	avrdude -p $(MCU) -c arduino -P $(PORT) -b $(BAUD) -D -U flash:w:$(or $(HEX_FILE),$(HEX)):i

clean:
	rm -rf $(BUILD)

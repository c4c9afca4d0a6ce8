# The leg firmware, its simulator harness and its host-side tests, from Debian packages only:
# gcc-avr avr-libc arduino-core-avr (firmware), simavr libsimavr2 (harness), gcc and clang
# with libclang-rt-14-dev (host tests, fuzzer). `make setup` installs them (scripts/setup).
#
#   make            firmware ELF + HEX (sizes printed), harness, host test programs
#   make test-c     run the host tests: the shared vectors, a long random test, the fuzzer
#   make ide        build the sketch with arduino-builder, as the Arduino IDE does
#   make config     regenerate quadarm_leg/config.h from the robot description
#   make clean
#
# Everything is written to build/ (gitignored).

B        := build
SKETCH   := quadarm_leg
ROBOT    ?= ../core/robots/seed.toml
PYTHON   ?= python3

ARDUINO  ?= /usr/share/arduino/hardware/arduino/avr
CORE     := $(ARDUINO)/cores/arduino
VARIANT  := $(ARDUINO)/variants/standard
MCU      := atmega328p
F_CPU    := 16000000L

AVR_CC   := avr-gcc
AVR_CXX  := avr-g++
# the Arduino IDE's own flags for an Uno (platform.txt); gcc-avr 5.4 needs DECIMAL_DIG for WString.cpp
AVR_DEFS := -mmcu=$(MCU) -DF_CPU=$(F_CPU) -DARDUINO=10807 -DARDUINO_AVR_UNO -DARDUINO_ARCH_AVR \
            -DDECIMAL_DIG=__DECIMAL_DIG__ -I$(CORE) -I$(VARIANT)
AVR_OPT  := -Os -g -flto -ffunction-sections -fdata-sections
AVR_CFLAGS   := $(AVR_DEFS) $(AVR_OPT) -std=gnu11 -Wall -Wextra -MMD
AVR_CXXFLAGS := $(AVR_DEFS) $(AVR_OPT) -std=gnu++11 -fpermissive -fno-exceptions -fno-threadsafe-statics -MMD
AVR_CORE_WARN := -w

SRC_C    := $(SKETCH)/imu.c $(SKETCH)/leg.c $(SKETCH)/proto.c
CORE_SRC := $(wildcard $(CORE)/*.c $(CORE)/*.cpp $(CORE)/*.S)
CORE_OBJ := $(patsubst $(CORE)/%,$(B)/core/%.o,$(CORE_SRC))
# in the order arduino-builder links them (the sketch, then its files by name): the same HEX
FW_OBJ   := $(B)/fw/$(SKETCH).ino.o $(B)/fw/imu.c.o $(B)/fw/leg.c.o $(B)/fw/proto.c.o
ELF      := $(B)/$(SKETCH).elf
HEX      := $(B)/$(SKETCH).hex

# simavr headers: the system's if libsimavr-dev is installed, otherwise extracted from its .deb
SIMAVR_SYS_INC := /usr/include/simavr
SIMAVR_INC := $(if $(wildcard $(SIMAVR_SYS_INC)/sim_avr.h),$(SIMAVR_SYS_INC),$(B)/simavr-dev/usr/include/simavr)
HOST_CC  := gcc
HOST_CFLAGS := -std=c11 -O2 -g -Wall -Wextra -Werror -D_GNU_SOURCE
FUZZ_CC  := clang
FUZZ_FLAGS := -g -O1 -fsanitize=fuzzer,address,undefined -fno-sanitize-recover=undefined

.PHONY: all firmware harness host fuzz test-c ide config check-config clean setup
.DELETE_ON_ERROR:

all: firmware harness host

setup:
	../scripts/setup

# ---- the generated header -----------------------------------------------------------------
config:
	$(PYTHON) gen_config.py $(ROBOT)

check-config:
	@$(PYTHON) gen_config.py $(ROBOT) --check

# ---- firmware -------------------------------------------------------------------------------
firmware: $(HEX)

$(B)/fw/$(SKETCH).ino.o: $(SKETCH)/$(SKETCH).ino | check-config
	@mkdir -p $(@D)
	$(AVR_CXX) $(AVR_CXXFLAGS) -Wall -Wextra -I$(SKETCH) -x c++ -include Arduino.h -c $< -o $@

$(B)/fw/%.c.o: $(SKETCH)/%.c | check-config
	@mkdir -p $(@D)
	$(AVR_CC) $(AVR_CFLAGS) -c $< -o $@

$(B)/core/%.c.o: $(CORE)/%.c
	@mkdir -p $(@D)
	@$(AVR_CC) $(AVR_CFLAGS) $(AVR_CORE_WARN) -c $< -o $@

$(B)/core/%.cpp.o: $(CORE)/%.cpp
	@mkdir -p $(@D)
	@$(AVR_CXX) $(AVR_CXXFLAGS) $(AVR_CORE_WARN) -c $< -o $@

$(B)/core/%.S.o: $(CORE)/%.S
	@mkdir -p $(@D)
	@$(AVR_CC) $(AVR_DEFS) -c -g -x assembler-with-cpp -flto -MMD $< -o $@

$(B)/core.a: $(CORE_OBJ)
	@rm -f $@
	avr-gcc-ar rcs $@ $^

$(ELF): $(FW_OBJ) $(B)/core.a
	$(AVR_CC) -mmcu=$(MCU) -Os -g -flto -fuse-linker-plugin -Wl,--gc-sections -o $@ $(FW_OBJ) $(B)/core.a -lm
	@avr-size -C --mcu=$(MCU) $@ | grep -E 'Program|Data'

$(HEX): $(ELF)
	avr-objcopy -O ihex -R .eeprom $< $@

# ---- simulator harness ----------------------------------------------------------------------
harness: $(B)/harness $(B)/stop.elf

$(B)/stop.elf: sim/stop.c
	@mkdir -p $(@D)
	$(AVR_CC) -mmcu=$(MCU) -Os -o $@ $<

$(B)/simavr-dev/usr/include/simavr/sim_avr.h:
	@mkdir -p $(B)/simavr-dev
	@echo "fetching the libsimavr-dev headers (the package is not installed: only its headers are needed)"
	cd $(B)/simavr-dev && rm -f libsimavr-dev_*.deb && apt-get download libsimavr-dev \
	  || { echo "cannot download libsimavr-dev: run make setup (it refreshes the package lists)" >&2; exit 1; }
	cd $(B)/simavr-dev && dpkg-deb -x libsimavr-dev_*.deb .
	@test -f $@ || { echo "libsimavr-dev has no sim_avr.h: cannot build the harness" >&2; exit 1; }

$(B)/harness: sim/harness.c $(SIMAVR_INC)/sim_avr.h
	@mkdir -p $(@D)
	$(HOST_CC) $(HOST_CFLAGS) -I$(SIMAVR_INC) -o $@ $< -l:libsimavr.so.2 -lutil -lpthread

# ---- host tests -----------------------------------------------------------------------------
host: $(B)/test_proto

$(B)/test_proto: test/test_proto.c $(SKETCH)/proto.c $(SKETCH)/proto.h
	@mkdir -p $(@D)
	$(HOST_CC) $(HOST_CFLAGS) -fsanitize=address,undefined -I$(SKETCH) -o $@ test/test_proto.c $(SKETCH)/proto.c

fuzz: $(B)/fuzz_proto

$(B)/fuzz_proto: test/fuzz_proto.c $(SKETCH)/proto.c $(SKETCH)/proto.h
	@mkdir -p $(@D)
	$(FUZZ_CC) $(FUZZ_FLAGS) -I$(SKETCH) -o $@ test/fuzz_proto.c $(SKETCH)/proto.c

FUZZ_RUNS ?= 1000000
FUZZ_SECONDS ?= 20
# the fuzzer starts from the wire bytes of the shared vectors
$(B)/fuzz-seeds/.stamp: vectors.txt
	@rm -rf $(@D) && mkdir -p $(@D)
	$(PYTHON) -c 'import sys, pathlib; [pathlib.Path(sys.argv[2], f[1]).write_bytes(bytes.fromhex(f[2])) for f in (l.split() for l in open(sys.argv[1])) if f and f[0] in ("ok", "bad")]' $< $(@D)
	@touch $@

test-c: $(B)/test_proto $(B)/fuzz_proto $(B)/fuzz-seeds/.stamp
	$(B)/test_proto vectors.txt
	$(B)/test_proto --random 300000
	@rm -rf $(B)/fuzz-corpus && mkdir -p $(B)/fuzz-corpus
	@$(B)/fuzz_proto -runs=$(FUZZ_RUNS) -max_total_time=$(FUZZ_SECONDS) -max_len=96 -seed=1 \
	  -artifact_prefix=$(B)/ $(B)/fuzz-corpus $(B)/fuzz-seeds > $(B)/fuzz.log 2>&1 \
	  || { tail -30 $(B)/fuzz.log; echo "fuzz_proto failed: the input is in $(B)/crash-*" >&2; exit 1; }
	@grep '^Done' $(B)/fuzz.log

# ---- the Arduino IDE's build ----------------------------------------------------------------
ide: check-config
	@mkdir -p $(B)/ide
	arduino-builder -compile -hardware /usr/share/arduino/hardware -hardware /usr/share/arduino-builder \
	  -tools /usr/bin -fqbn arduino:avr:uno -prefs=compiler.cpp.extra_flags=-DDECIMAL_DIG=__DECIMAL_DIG__ \
	  -prefs=compiler.c.extra_flags=-DDECIMAL_DIG=__DECIMAL_DIG__ \
	  -build-path $(abspath $(B)/ide) $(abspath $(SKETCH)/$(SKETCH).ino)

clean:
	rm -rf $(B)

-include $(wildcard $(B)/fw/*.d $(B)/core/*.d)

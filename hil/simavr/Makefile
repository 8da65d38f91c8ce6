# The simavr harness (Debian: simavr libsimavr-dev): `make` -> build/rig_sim.
BUILD ?= build
CFLAGS ?= -O2 -Wall
SIMAVR_CFLAGS := -I/usr/include/simavr
SIMAVR_LIBS := -lsimavr

.PHONY: all check-toolchain clean
all: check-toolchain $(BUILD)/rig_sim

check-toolchain:
	@test -f /usr/include/simavr/sim_avr.h || { echo "simavr harness: libsimavr-dev not installed" >&2; exit 2; }

$(BUILD)/rig_sim: rig_sim.c
	@mkdir -p $(BUILD)
	$(CC) $(CFLAGS) $(SIMAVR_CFLAGS) -o $@ $< $(SIMAVR_LIBS) -lutil

clean:
	rm -rf $(BUILD)

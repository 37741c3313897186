# The C examples and tests against include/dmat.h and libdmat.
#   make -C bindings/c                       # into bindings/c/build, debug libdmat
#   make -C bindings/c LIBDIR=/abs/target/release BUILD=/tmp/out SANITIZE=address,undefined
DMAT_ROOT ?= $(abspath $(CURDIR)/../..)
INCLUDE ?= $(DMAT_ROOT)/include
LIBDIR ?= $(DMAT_ROOT)/target/debug
BUILD ?= build
CC ?= cc
CFLAGS ?= -std=c11 -O1 -g -Wall -Wextra -Wpedantic -Werror
SANITIZE ?=
ifneq ($(SANITIZE),)
  SANFLAGS := -fsanitize=$(SANITIZE) -fno-omit-frame-pointer -fno-sanitize-recover=all
endif
LDLIBS = -L$(LIBDIR) -ldmat -lpthread -lm -Wl,-rpath,$(abspath $(LIBDIR))
PROGRAMS = simulator cycles threads parity

all: $(addprefix $(BUILD)/,$(PROGRAMS))

$(BUILD)/%: %.c $(INCLUDE)/dmat.h | $(BUILD)
	$(CC) $(CFLAGS) $(SANFLAGS) -I$(INCLUDE) $< -o $@ $(LDLIBS)

$(BUILD):
	mkdir -p $@

clean:
	rm -rf $(BUILD)

.PHONY: all clean

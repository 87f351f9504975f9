# firmware_stm32/Makefile - cross build for the STM32F429 (Cortex-M4F) with arm-none-eabi-gcc.
#
#   make -C firmware_stm32 board            board layer + MS5837 driver -> $(BUILD)/board/*.o, $(BUILD)/app/*.o
#   make -C firmware_stm32 board-test-elf   board bring-up self-test    -> $(BUILD)/board_selftest.elf (+ .map)
#   make -C firmware_stm32 firmware GEN=dir  the application (app + driver + generated controller
#                                           in GEN, from `abcdepth generate`) -> $(BUILD)/abc-depth.elf,
#                                           .bin, .hex, .map; prints the size
#   make -C firmware_stm32 clean
#
# SIGNING=dir (make firmware SIGNING_KEY=FILE sets it) compiles telemetry.c with -DABC_SIGNING and
# the generated dir/abc_signing_key.h: MAVLink 2 signing with that key (docs/telemetry.md).
#
# BUILD defaults to build/firmware under the repository root; give an absolute path to move it
# (a relative one is taken from firmware_stm32/, since make -C changes directory).
# EXTRA_CFLAGS adds flags, e.g. board_config.h overrides: EXTRA_CFLAGS=-DBOARD_I2C_SPEED_HZ=400000u
# (a changed flag rebuilds every object; the PWM and UART settings come from the profile).
# Debian: apt-get install gcc-arm-none-eabi libnewlib-arm-none-eabi (GCC 12.2 on Debian 12).

FW_DIR := $(patsubst %/,%,$(dir $(abspath $(lastword $(MAKEFILE_LIST)))))
ROOT   := $(abspath $(FW_DIR)/..)
BUILD  ?= $(ROOT)/build/firmware

CROSS ?= arm-none-eabi-
SIGNING ?=
CC    := $(CROSS)gcc
SIZE  := $(CROSS)size

ARCH     := -mcpu=cortex-m4 -mthumb -mfloat-abi=hard -mfpu=fpv4-sp-d16
EXTRA_CFLAGS ?=
CFLAGS   := $(ARCH) -Os -std=c99 -ffunction-sections -fdata-sections -Wall -Wextra -Werror \
            -ffp-contract=off -fno-math-errno -g -MMD -MP -fcallgraph-info=su $(EXTRA_CFLAGS)
CPPFLAGS := -I$(FW_DIR)/board -I$(FW_DIR)/hal -I$(FW_DIR)/app
LDSCRIPT := $(FW_DIR)/ld/stm32f429_memory.ld
LDFLAGS  := $(ARCH) --specs=nano.specs -nostartfiles -Wl,--gc-sections -Wl,--fatal-warnings \
            -L$(FW_DIR)/ld -T$(LDSCRIPT)

BOARD_SRCS := startup.c clock.c systick.c board.c pwm.c i2c.c uart.c iwdg.c flash.c hal_stm32.c
APP_SRCS   := ms5837.c
BOARD_OBJS := $(addprefix $(BUILD)/board/,$(BOARD_SRCS:.c=.o))
APP_OBJS   := $(addprefix $(BUILD)/app/,$(APP_SRCS:.c=.o))
SELFTEST_OBJ := $(BUILD)/board/selftest_main.o
SELFTEST_ELF := $(BUILD)/board_selftest.elf
SELFTEST_MAP := $(BUILD)/board_selftest.map

# Without the cross compiler, every goal but clean stops here with one line saying what to install.
ifneq ($(filter-out clean,$(or $(MAKECMDGOALS),board)),)
ifeq ($(shell command -v $(CC) 2>/dev/null),)
$(error $(CC) not found: install it (Debian: apt-get install gcc-arm-none-eabi libnewlib-arm-none-eabi))
endif
endif

# ---- the application ELF ------------------------------------------------------------------
GEN      ?= $(BUILD)/generated
FW_ELF   := $(BUILD)/abc-depth.elf
FW_APP_SRCS := app.c calib.c main.c telemetry.c gcs.c param_proto.c params.c param_store.c abc_mavlink.c
# the MAVLink C library, generated at build time by pymavlink's mavgen (make firmware does it)
MAVLINK  ?= $(BUILD)/mavlink
FW_APP_OBJS := $(addprefix $(BUILD)/app/,$(FW_APP_SRCS:.c=.o))
CTL_OBJ  := $(BUILD)/generated_obj/abc_controller.o
# Every object of the application build includes the generated settings (abc_app_config.h,
# from the profile) through board_config.h or app.h, so -MMD makes each depend on it: a changed
# profile rebuilds exactly what it reaches. A changed flag rebuilds everything (flags stamp).
APPCFG    = $(GEN)/abc_app_config.h
FW_BUILD  := $(BUILD)/fw

.PHONY: board board-test-elf firmware clean

board: $(BOARD_OBJS) $(APP_OBJS)

board-test-elf: board $(SELFTEST_ELF)
	$(SIZE) $(SELFTEST_ELF)

$(SELFTEST_ELF): $(SELFTEST_OBJ) $(BOARD_OBJS) $(LDSCRIPT) $(FW_DIR)/ld/sections.ld
	$(CC) $(LDFLAGS) -Wl,-Map=$(SELFTEST_MAP) -o $@ $(SELFTEST_OBJ) $(BOARD_OBJS)

firmware:
	@test -f $(APPCFG) || { echo "$(APPCFG) missing: run abcdepth generate --out $(GEN) first (make firmware does)"; exit 1; }
	@test -f $(MAVLINK)/common/mavlink.h || { echo "$(MAVLINK)/common/mavlink.h missing: run mavgen first (make firmware does)"; exit 1; }
	@test -f $(MAVLINK)/abc_mavlink_rx.h || { echo "$(MAVLINK)/abc_mavlink_rx.h missing: run codegen.telemetry.generate_mavlink first (make firmware does)"; exit 1; }
	@test -z "$(SIGNING)" || test -f $(SIGNING)/abc_signing_key.h || { echo "$(SIGNING)/abc_signing_key.h missing: build with make firmware SIGNING_KEY=FILE"; exit 1; }
	$(MAKE) --no-print-directory -f $(FW_DIR)/Makefile BUILD=$(FW_BUILD) GEN=$(GEN) MAVLINK=$(MAVLINK) SIGNING=$(SIGNING) EXTRA_CFLAGS="-DABC_APP_SETTINGS -I$(GEN) $(EXTRA_CFLAGS)" fw-elf
	cp $(FW_BUILD)/abc-depth.elf $(FW_BUILD)/abc-depth.bin $(FW_BUILD)/abc-depth.hex $(FW_BUILD)/abc-depth.map $(BUILD)/
	$(SIZE) $(BUILD)/abc-depth.elf

.PHONY: fw-elf
fw-elf: $(FW_ELF)

$(FW_ELF): $(BOARD_OBJS) $(APP_OBJS) $(FW_APP_OBJS) $(CTL_OBJ) $(LDSCRIPT) $(FW_DIR)/ld/sections.ld
	$(CC) $(LDFLAGS) -Wl,-Map=$(BUILD)/abc-depth.map -o $@ $(BOARD_OBJS) $(APP_OBJS) $(FW_APP_OBJS) $(CTL_OBJ) -lm
	$(CROSS)objcopy -O binary $@ $(BUILD)/abc-depth.bin
	$(CROSS)objcopy -O ihex $@ $(BUILD)/abc-depth.hex

$(BUILD)/app/app.o $(BUILD)/app/calib.o $(BUILD)/app/main.o $(BUILD)/app/telemetry.o $(BUILD)/app/gcs.o $(BUILD)/app/param_proto.o \
  $(BUILD)/app/params.o $(BUILD)/app/param_store.o $(BUILD)/app/abc_mavlink.o: CPPFLAGS += -I$(GEN) -isystem $(MAVLINK)

ifneq ($(SIGNING),)
$(BUILD)/app/telemetry.o $(BUILD)/app/gcs.o $(BUILD)/app/param_proto.o $(BUILD)/app/params.o: CPPFLAGS += -DABC_SIGNING -I$(SIGNING)
endif

$(CTL_OBJ): $(GEN)/abc_controller.c $(GEN)/abc_controller.h $(GEN)/abc_config.h | $(BUILD)/generated_obj
	$(CC) $(CFLAGS) -Wshadow -Wconversion -I$(GEN) -c $< -o $@

$(BUILD)/generated_obj:
	mkdir -p $@

$(BUILD)/board/%.o: $(FW_DIR)/board/%.c | $(BUILD)/board
	$(CC) $(CPPFLAGS) $(CFLAGS) -c $< -o $@

$(BUILD)/app/%.o: $(FW_DIR)/app/%.c | $(BUILD)/app
	$(CC) $(CPPFLAGS) $(CFLAGS) -c $< -o $@

$(BUILD)/board $(BUILD)/app:
	mkdir -p $@

# the compile flags as a file that changes only when they do; every object depends on it
FLAGS_STAMP := $(BUILD)/flags.stamp
$(shell mkdir -p $(BUILD) && echo '$(CC) $(CPPFLAGS) $(CFLAGS) SIGNING=$(SIGNING)' | cmp -s - $(FLAGS_STAMP) || echo '$(CC) $(CPPFLAGS) $(CFLAGS) SIGNING=$(SIGNING)' > $(FLAGS_STAMP))
$(BOARD_OBJS) $(APP_OBJS) $(FW_APP_OBJS) $(CTL_OBJ) $(SELFTEST_OBJ): $(FLAGS_STAMP)

clean:
	rm -rf $(BUILD)/board $(BUILD)/app $(BUILD)/fw $(BUILD)/generated_obj $(SELFTEST_ELF) $(SELFTEST_MAP) \
	       $(BUILD)/abc-depth.elf $(BUILD)/abc-depth.bin $(BUILD)/abc-depth.hex $(BUILD)/abc-depth.map

-include $(wildcard $(BUILD)/board/*.d $(BUILD)/app/*.d $(BUILD)/generated_obj/*.d)

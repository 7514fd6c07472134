# Native host build of the firmware.
#   make                      -> build/host/orthosis (optimised)
#   make VARIANT=host-asan    -> build/host-asan/orthosis (ASan + UBSan, what the tests run)
#   make NJ=3 [VARIANT=..]    -> build/host-nj3/orthosis, echo, libfwcore.so: the core for a device
#                                of 3 joints of the orthosis's hardware class (1..8), built from the
#                                tree build/host-nj3/src (firmware_link/codegen.py --tree: these
#                                sources, core/gen generated for 3 joints); NJ defaults to the
#                                committed core/gen's FW_NJ (the default profile's), that build's
#   make NJ=7 DRIVES=ttttttt FT=1 DEADMAN=1 [VARIANT=..]
#                             -> build/host-nj7-ttttttt-ft-dm/...: a device with torque drives
#                                (DRIVES: one letter per joint, p pwm / t torque), the F/T sensor
#                                (FT=1) and the dead-man button (DEADMAN=1); the build folder is
#                                build/<variant>-<tag>, tag = firmware_link.devicecat.DeviceSpec.tag
#                                (nj<n>[-<drives> if any t][-ft][-dm]); all p without extras is NJ=n's
#   make NJ=.. [DRIVES=..] qemu  -> build/qemu-<tag>/*.elf: the ARM build (below) of that device
#   make NJ=.. [DRIVES=..] fuzz  -> build/fuzz-<tag>/fuzz_frame, fuzz_fw: the harnesses for that device
#   make gen                  -> regenerate catalogue.dbc and core/gen/ (2 joints) from the generator
#   make fuzz                 -> build/fuzz/fuzz_frame, fuzz_fw (libFuzzer + ASan + UBSan, clang)
#   make fuzz-run             -> run each for FUZZ_RUNS executions (default 10^7, inputs up to
#                                FUZZ_MAX_LEN bytes, default 256; not in CI): firmware/fuzz/README.md
VARIANT ?= host
# the committed core/gen's joint count (firmware_link/codegen.py writes it from the default profile)
DEFAULT_NJ := $(or $(shell sed -n 's/^\#define FW_NJ \([0-9]*\)$$/\1/p' core/gen/fw_joints.h),\
	$(error core/gen/fw_joints.h has no FW_NJ: python -m firmware_link.codegen))
NJ ?= $(DEFAULT_NJ)
DRIVES ?=
FT ?= 0
DEADMAN ?= 0
DEVTAG := nj$(NJ)$(if $(findstring t,$(DRIVES)),-$(DRIVES))$(if $(filter 1,$(FT)),-ft)$(if $(filter 1,$(DEADMAN)),-dm)
ifneq ($(DEVTAG),nj$(DEFAULT_NJ))
# --- a device of NJ joints (DRIVES, FT, DEADMAN): its own source tree and build directory ------
NJBUILD := build/$(VARIANT)-$(DEVTAG)
NJSRC := $(NJBUILD)/src
REPO := $(abspath $(CURDIR)/..)
DEVARGS := --joints $(NJ)$(if $(findstring t,$(DRIVES)), --drives $(DRIVES))$(if $(filter 1,$(FT)), --ft)$(if $(filter 1,$(DEADMAN)), --deadman)

# the tree's own core/gen is the device's: its default build (NJ, no DRIVES/FT/DEADMAN) is this one
NJSUB := NJ=$(NJ) DRIVES= FT=0 DEADMAN=0
all: nj-tree
	$(MAKE) -C $(NJSRC) VARIANT=$(VARIANT) $(NJSUB) BUILD=$(abspath $(NJBUILD)) all

# the ARM build and the fuzz harnesses of the device, from the same tree
qemu qemu-size: nj-tree
	$(MAKE) -C $(NJSRC) $(NJSUB) QBUILD=$(abspath build/qemu-$(DEVTAG)) $@

fuzz fuzz-run fuzz-run-frame fuzz-run-fw: nj-tree
	$(MAKE) -C $(NJSRC) $(NJSUB) FUZZ_DIR=$(abspath build/fuzz-$(DEVTAG)) $@

nj-tree:
	cd $(REPO) && PYTHONPATH=$(REPO)$${PYTHONPATH:+:$$PYTHONPATH} python3 -m firmware_link.codegen $(DEVARGS) --tree $(abspath $(NJSRC))

.PHONY: all nj-tree qemu qemu-size fuzz fuzz-run fuzz-run-frame fuzz-run-fw
else
BUILD := build/$(VARIANT)
CC ?= gcc
WARN := -std=c99 -Wall -Wextra -Werror -Wconversion -Wshadow -Wstrict-prototypes -Wpedantic
ifeq ($(VARIANT),host-asan)
OPT := -O1 -g -fno-omit-frame-pointer -fsanitize=address,undefined -fno-sanitize-recover=all
LDOPT := -fsanitize=address,undefined
else
OPT := -O2 -g
LDOPT :=
endif
CFLAGS += $(WARN) $(OPT) -MMD -MP
LDLIBS := -lm

CORE := core/fw.c core/frame.c core/traj.c core/ctl_pid.c core/motor.c core/model.c core/ctl_smc.c core/ctl_asmc.c core/impedance.c core/diff_sta.c core/fuzzy.c core/ctl_fsmc.c core/est_momentum.c core/est_kf.c core/gen/proto_msgs.c core/gen/fw_glue.c
CORE_OBJ := $(patsubst %.c,$(BUILD)/%.o,$(CORE))

all: $(BUILD)/orthosis $(BUILD)/echo $(BUILD)/libfwcore.so

$(BUILD)/orthosis: $(CORE_OBJ) $(BUILD)/port/host/main.o $(BUILD)/port/host/slcan.o
	$(CC) $(LDOPT) -o $@ $^ $(LDLIBS)

$(BUILD)/echo: $(BUILD)/tools/echo.o
	$(CC) $(LDOPT) -o $@ $^

# The core as a shared library: the back-to-back tests (ctypes) and the
# in-process tier (--firmware inproc), whose port is port/inproc/inproc.c.
INPROC := port/inproc/inproc.c
$(BUILD)/libfwcore.so: $(CORE) $(INPROC) $(wildcard core/*.h core/gen/*.h)
	@mkdir -p $(dir $@)
	$(CC) $(WARN) -O2 -fPIC -shared -o $@ $(CORE) $(INPROC) $(LDLIBS)

$(BUILD)/%.o: %.c
	@mkdir -p $(dir $@)
	$(CC) $(CFLAGS) -c -o $@ $<

gen:
	cd .. && python3 -m firmware_link.codegen

# libFuzzer harnesses (fuzz/): the frame decoder, and the whole input path
# (decode -> fw_on_message -> the control step -> what the firmware sends).
FUZZ_CC ?= clang
FUZZ_RUNS ?= 10000000
FUZZ_MAX_LEN ?= 256
FUZZ_ARGS ?=
FUZZ_DIR := build/fuzz
FUZZ_CFLAGS := -std=c99 -Wall -Wextra -g -O1 -fno-omit-frame-pointer \
	-fsanitize=fuzzer,address,undefined -fno-sanitize-recover=all

fuzz: $(FUZZ_DIR)/fuzz_frame $(FUZZ_DIR)/fuzz_fw

$(FUZZ_DIR)/fuzz_frame: fuzz/fuzz_frame.c core/frame.c core/frame.h
	@mkdir -p $(dir $@)
	$(FUZZ_CC) $(FUZZ_CFLAGS) -o $@ fuzz/fuzz_frame.c core/frame.c

$(FUZZ_DIR)/fuzz_fw: fuzz/fuzz_fw.c $(CORE) $(wildcard core/*.h core/gen/*.h)
	@mkdir -p $(dir $@)
	$(FUZZ_CC) $(FUZZ_CFLAGS) -o $@ fuzz/fuzz_fw.c $(CORE) $(LDLIBS)

# One harness: make fuzz-run-frame / fuzz-run-fw; both: make fuzz-run. Each keeps its
# corpus in build/fuzz/corpus-<name> and writes a crashing input to build/fuzz/.
fuzz-run: fuzz-run-frame fuzz-run-fw

fuzz-run-%: $(FUZZ_DIR)/fuzz_%
	@mkdir -p $(FUZZ_DIR)/corpus-$*
	$(FUZZ_DIR)/fuzz_$* -runs=$(FUZZ_RUNS) -max_len=$(FUZZ_MAX_LEN) -print_final_stats=1 \
		-artifact_prefix=$(FUZZ_DIR)/$*- $(FUZZ_ARGS) $(FUZZ_DIR)/corpus-$*

clean:
	rm -rf build

.PHONY: all gen clean fuzz fuzz-run
-include $(CORE_OBJ:.o=.d) $(BUILD)/port/host/main.d $(BUILD)/port/host/slcan.d $(BUILD)/tools/echo.d

# --- Cortex-M4F under QEMU (mps2-an386), docs/qemu.md ---------------------
#   make qemu                 -> build/qemu/orthosis.elf (the link on UART0), orthosis-eth.elf
#                                (the link in datagrams on the LAN9118: faster under QEMU), echo.elf
#                                and echo-eth.elf (the link floors);
#                                calib.elf, the instruction-count calibration;
#                                libm_check.elf, newlib's sinf/cosf/expf against the host's)
# Hard-float ABI as on the TM4C1294; the same warnings as the host build.
ARM_CC ?= arm-none-eabi-gcc
ARM_SIZE ?= arm-none-eabi-size
QBUILD := build/qemu
ARM_ARCH := -mcpu=cortex-m4 -mthumb -mfpu=fpv4-sp-d16 -mfloat-abi=hard
ARM_CFLAGS := $(WARN) $(ARM_ARCH) -O2 -g -ffunction-sections -fdata-sections -fstack-usage -MMD -MP
ARM_LDFLAGS := $(ARM_ARCH) -nostartfiles -T port/qemu/mps2-an386.ld -Wl,--gc-sections \
	--specs=nano.specs --specs=nosys.specs
QPORT_BASE := port/qemu/startup.c port/qemu/clock.c port/qemu/console.c port/qemu/rx_ring.c
QPORT := $(QPORT_BASE) port/qemu/uart.c
QCORE_OBJ := $(patsubst %.c,$(QBUILD)/%.o,$(CORE) $(QPORT))
# the same firmware with the LAN9118 datagram link instead of UART0 (docs/qemu.md, "Speed")
QBASE_OBJ := $(patsubst %.c,$(QBUILD)/%.o,$(CORE) $(QPORT_BASE))
QETH_OBJ := $(QBUILD)/port/qemu/eth.o

qemu: $(QBUILD)/orthosis.elf $(QBUILD)/orthosis-eth.elf $(QBUILD)/echo.elf $(QBUILD)/echo-eth.elf \
	$(QBUILD)/calib.elf $(QBUILD)/libm_check.elf

$(QBUILD)/orthosis.elf: $(QCORE_OBJ) $(QBUILD)/port/qemu/main.o port/qemu/mps2-an386.ld
	$(ARM_CC) $(ARM_LDFLAGS) -Wl,-Map=$(QBUILD)/orthosis.map -o $@ $(filter %.o,$^) -lm

$(QBUILD)/orthosis-eth.elf: $(QBASE_OBJ) $(QETH_OBJ) $(QBUILD)/port/qemu/main.o port/qemu/mps2-an386.ld
	$(ARM_CC) $(ARM_LDFLAGS) -Wl,-Map=$(QBUILD)/orthosis-eth.map -o $@ $(filter %.o,$^) -lm

$(QBUILD)/echo.elf: $(patsubst %.c,$(QBUILD)/%.o,$(QPORT)) $(QBUILD)/port/qemu/echo.o port/qemu/mps2-an386.ld
	$(ARM_CC) $(ARM_LDFLAGS) -o $@ $(filter %.o,$^)

$(QBUILD)/echo-eth.elf: $(patsubst %.c,$(QBUILD)/%.o,$(QPORT_BASE)) $(QETH_OBJ) $(QBUILD)/port/qemu/echo.o \
	port/qemu/mps2-an386.ld
	$(ARM_CC) $(ARM_LDFLAGS) -o $@ $(filter %.o,$^)

$(QBUILD)/calib.elf: $(patsubst %.c,$(QBUILD)/%.o,$(QPORT)) $(QBUILD)/port/qemu/calib.o port/qemu/mps2-an386.ld
	$(ARM_CC) $(ARM_LDFLAGS) -o $@ $(filter %.o,$^)

$(QBUILD)/libm_check.elf: $(patsubst %.c,$(QBUILD)/%.o,$(QPORT)) $(QBUILD)/port/qemu/libm_check.o port/qemu/mps2-an386.ld
	$(ARM_CC) $(ARM_LDFLAGS) -o $@ $(filter %.o,$^) -lm

$(QBUILD)/%.o: %.c
	@mkdir -p $(dir $@)
	$(ARM_CC) $(ARM_CFLAGS) -c -o $@ $<

qemu-size: $(QBUILD)/orthosis.elf
	$(ARM_SIZE) -A $<

.PHONY: qemu qemu-size
-include $(QCORE_OBJ:.o=.d) $(QETH_OBJ:.o=.d) $(QBUILD)/port/qemu/main.d $(QBUILD)/port/qemu/echo.d $(QBUILD)/port/qemu/calib.d $(QBUILD)/port/qemu/libm_check.d
endif

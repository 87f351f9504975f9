# Thin wrappers over the abcdepth CLI.  A fresh clone needs only `make demo` and `make test`.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
OUT    ?= out

.PHONY: setup demo test test-fast bench firmware flash clean goldens fuzz pil-image

setup: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test]'
	touch $@

ABCDEPTH := $(VENV)/bin/abcdepth

demo: setup
	$(ABCDEPTH) generate --profile paper --out $(OUT)/generated
	$(ABCDEPTH) verify --profile paper --steps 4000
	@if command -v arm-none-eabi-gcc >/dev/null; then $(MAKE) --no-print-directory firmware; \
	 else echo "demo: skipped the firmware cross-build: arm-none-eabi-gcc not found" \
	   "(Debian: apt-get install gcc-arm-none-eabi libnewlib-arm-none-eabi)"; fi
	$(ABCDEPTH) experiments --controller c --out $(OUT)/experiments_c
	$(ABCDEPTH) experiments --out $(OUT)/experiments
	@echo "demo: reports in $(OUT)/experiments/report.md (float64 reference) and $(OUT)/experiments_c/report.md (generated C)"

# FIRMWARE_OUT=DIR builds somewhere else than build/firmware (the tutorial test does)
FIRMWARE_OUT ?= $(CURDIR)/build/firmware
FW_BUILD := $(FIRMWARE_OUT)

# generate the controller for the default profile (PROFILE=..., and LAW=my_law.py for a law file of
# your own, docs/laws.md), then cross-compile the whole firmware
firmware: setup
	@command -v arm-none-eabi-gcc >/dev/null || { echo "firmware: arm-none-eabi-gcc not found; install it" \
	  "(Debian: apt-get install gcc-arm-none-eabi libnewlib-arm-none-eabi)"; exit 1; }
	$(ABCDEPTH) generate --profile $(or $(PROFILE),paper) $(if $(LAW),--law $(LAW)) --out $(FW_BUILD)/generated
	$(PY) -c "from codegen.telemetry import generate_mavlink; generate_mavlink('$(FW_BUILD)/mavlink')"
	@# SIGNING_KEY=FILE (from abcdepth keygen) builds MAVLink signing in: the key becomes a header in the
	@# build directory only (mode 0600); nothing here prints it. Without it, any old header is removed.
	@if [ -n "$(SIGNING_KEY)" ]; then $(PY) -m host.telemetry.signing header "$(SIGNING_KEY)" $(FW_BUILD)/signing/abc_signing_key.h \
	   && echo "firmware: signing with the key in $(SIGNING_KEY)"; else rm -f $(FW_BUILD)/signing/abc_signing_key.h; fi
	$(MAKE) --no-print-directory -C firmware_stm32 firmware BUILD=$(FW_BUILD) GEN=$(FW_BUILD)/generated MAVLINK=$(FW_BUILD)/mavlink \
	  $(if $(SIGNING_KEY),SIGNING=$(FW_BUILD)/signing)

# the board's PIL image (docs/pil.md "PIL over the serial port"): the board layer and the generated controller
# of PROFILE (LAW=file) behind the PIL protocol on USART1 at PIL_BAUD; prints the ELF's path (a .bin beside it)
pil-image: setup
	@command -v arm-none-eabi-gcc >/dev/null || { echo "pil-image: arm-none-eabi-gcc not found; install it" \
	  "(Debian: apt-get install gcc-arm-none-eabi libnewlib-arm-none-eabi)"; exit 1; }
	$(ABCDEPTH) pil --build --profile $(or $(PROFILE),paper) $(if $(LAW),--law $(LAW)) --baud $(or $(PIL_BAUD),115200)

flash: firmware
	@if command -v st-flash >/dev/null; then st-flash --reset write $(FW_BUILD)/abc-depth.bin 0x08000000; \
	elif command -v openocd >/dev/null; then openocd -f interface/stlink.cfg -f target/stm32f4x.cfg \
	  -c "program $(FW_BUILD)/abc-depth.elf verify reset exit"; \
	else echo "flash: neither st-flash nor openocd found; install one (Debian: apt-get install stlink-tools," \
	  "or apt-get install openocd) and connect an ST-LINK to the board's SWD pins"; exit 1; fi

# everything (what CI runs, .ci/run)
test: setup
	$(PY) -m pytest

# the edit-test loop: the tests not marked slow (tests/conftest.py SLOW), across the cores, with
# Hypothesis's fast profile (fewer examples; HYPOTHESIS_PROFILE=default for the full counts)
test-fast: setup
	HYPOTHESIS_PROFILE=$(or $(HYPOTHESIS_PROFILE),fast) $(PY) -m pytest -m "not slow" -n auto

# the uplink fuzzer (fuzz/): libFuzzer + ASan + UBSan on the host port, unsigned and signed, SECONDS each
fuzz: setup
	$(PY) fuzz/run.py --seconds $(or $(SECONDS),60)

# rewrite the generated-C goldens of the bundled profiles (after an intended template or profile change)
goldens: setup
	$(PY) -m codegen.goldens tests/golden

bench: setup
	$(PY) bench/run_all.py

clean:
	rm -rf $(OUT) build .pytest_cache .hypothesis *.egg-info

/*
 * snapshot_section.h - included first into every source of the libFuzzer build (fuzz/run.py, -include): every
 * global and static defined after it goes into the sections abc_state_bss / abc_state_data, so that the harness
 * can keep the booted state once and copy it back per input (fuzz_uplink.c, FUZZ_SNAPSHOT). fuzz_uplink.c puts
 * its own state back into the default sections.
 */
#pragma clang section bss="abc_state_bss" data="abc_state_data"

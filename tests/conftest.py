"""Shared test setup: the test tiers and the Hypothesis profiles. Helpers that tests and benchmarks share
live in the library (codegen.profile_cases), so nothing imports this file by name.

Tiers: `make test` runs everything (CI does); `make test-fast` (`pytest -m "not slow" -n auto`) leaves out
the tests SLOW names. A test is slow when it runs real processes or long computations: MAVProxy, the live
logger on a pty, signing relays, `make firmware`, the virtual board's ELF runs, cross-builds of the
firmware, Dask and worker processes, the fuzzer, long sweeps, calibrations and experiments. The table was
drawn from `pytest --durations=0` per folder on a warm checkout: a test above about 2 s, or one whose
module fixture is that slow, or one that drives a live process over a pty or a socket. (The PIL tests
stay fast: with the image cached in build/pil each takes under 2 s on the emulated core.)
tests/test_repo_hygiene.py checks that every entry still names a test file or function.

Hypothesis profiles, chosen by HYPOTHESIS_PROFILE (unset: default; make test-fast: fast; .ci/run: ci).
No test overrides the profile's example count with a number of its own: a test whose claim needs more
(or, when each example builds C, fewer) examples than the profile's asks for a multiple of it,
`settings(max_examples=k * settings.default.max_examples)`, so that the default profile gives the count
the test was written with and the fast one scales it down by the same factor. No profile has a deadline
or the too_slow health check: both measure wall time, which a loaded machine stretches."""
import os

import pytest
from hypothesis import HealthCheck, settings

_QUIET = dict(deadline=None, suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("default", max_examples=100, **_QUIET)      # Hypothesis's own count
settings.register_profile("fast", max_examples=20, **_QUIET)          # the edit-test loop
settings.register_profile("ci", max_examples=100, print_blob=True, database=None, **_QUIET)   # a fresh machine
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "default"))

# A folder ("tests/vboard/"), a file ("tests/x.py") or a test ("tests/x.py::test_name", all its parameters).
SLOW = (
    "tests/vboard/",                    # the firmware ELF on the virtual board (builds four images per session)
    "tests/fuzz/",                      # libFuzzer runs; the sanitizer builds of the replay harness
    "tests/firmware/test_power_cut.py",             # 100 power cuts and power-ons of the host build
    "tests/telemetry/test_param_coalescing.py",     # minutes of simulated PARAM_SET floods
    "tests/host/test_calibrate_firmware.py",        # `abcdepth vehicle --pty` processes, minutes of board time
    "tests/host/test_experiments.py",               # E1-E3 on three controllers (module fixture)
    "tests/host/test_cli_json.py",                  # every command end to end, a cross-built ELF
    "tests/sweep/test_sweep_equals_sim.py",         # sweeps against the simulator
    "tests/host/test_preview.py::test_e2_known_ahead_pid",   # E2 twice, 267 s each with a 120 s warm-up
    "tests/sweep/test_executors.py",                # worker processes, a Dask cluster
    "tests/sweep/test_cli_sweep.py::test_sweep_command_and_write_plant",
    "tests/telemetry/test_ground_stations.py",      # MAVProxy, the QGroundControl start-up sequence
    "tests/telemetry/test_end_to_end.py",           # vehicle and logger processes over a pty
    "tests/firmware/test_firmware_build.py",        # cross-builds of the firmware
    "tests/codegen/test_profile_property.py",       # host and target builds per drawn profile
    "tests/codegen/test_law_tutorial.py::test_the_tutorial_runs_from_an_empty_directory",   # make firmware
    "tests/codegen/test_law_tutorial.py::test_the_whole_firmware_on_the_host_port_flies_a_law_file",
    "tests/codegen/test_law.py::test_the_table_exponential_is_bit_for_bit_and_bounded",
    "tests/codegen/test_pid_variant.py::test_firmware_host_port_flies_e1_with_the_pid",
    "tests/codegen/test_pid_variant.py::test_firmware_pwm_equals_the_c_pid_fed_the_same_depths",
    "tests/codegen/test_pid_variant.py::test_telemetry_frames_name_the_law",
    "tests/codegen/test_pid_variant.py::test_firmware_cross_builds_with_the_pid",
    "tests/host/test_calibrate.py::test_paper_vehicle_calibration_meets_the_targets",
    "tests/host/test_calibrate.py::test_other_plants_meet_the_targets",
    "tests/host/test_calibrate.py::test_calibrated_profile_tracks_e1_as_well_as_the_true_dead_zone",
    "tests/host/test_calibrate.py::test_cli_json_files_and_log_round_trip",
    "tests/host/test_lockstep.py::test_cli_verify_json_and_asan_build",
    # abcdepth tune end to end (module fixture: two tunings with verification, worker processes), calibrate --tune
    "tests/host/test_tune.py::test_tune_writes_a_profile_with_the_fitted_dead_zone_that_generates",
    "tests/host/test_tune.py::test_tune_is_deterministic_whatever_the_workers",
    "tests/host/test_tune.py::test_the_tuned_profile_scores_no_worse_than_the_default_on_the_fitted_distribution",
    "tests/host/test_tune.py::test_the_verification_compares_both_on_the_same_other_plants",
    "tests/host/test_tune.py::test_calibrate_tune_end_to_end_on_the_simulated_vehicle",
    "tests/firmware/test_app_host.py::test_e1_with_the_firmware_meets_the_claims",
    "tests/firmware/test_app_host.py::test_firmware_pwm_equals_c_controller_fed_the_same_depths",
    "tests/firmware/test_contract.py::"
    "test_elf_carries_the_profile_settings_and_a_profile_change_rebuilds_what_it_reaches",
    "tests/firmware/test_contract.py::test_host_port_uses_the_profile_neutral_at_boot_in_failsafe_and_the_baud",
    "tests/firmware/test_gate.py::test_fail_periods_hold_the_last_sample_then_trip",
    "tests/firmware/test_gate.py::test_gate_does_not_slow_a_full_thrust_dive_or_climb",
    "tests/firmware/test_gate.py::test_02ba_profile_accepts_both_02ba_product_types_and_refuses_the_30ba",
    "tests/firmware/test_gate.py::test_nack_rate_keeps_e1_rmse_within_10_percent",
    "tests/telemetry/test_gcs.py::test_the_log_rolls_over_and_waits_for_a_neutral_thruster_to_erase",
    "tests/telemetry/test_signing.py::test_make_firmware_signing_key_builds_it_in_and_never_prints_it",
    "tests/telemetry/test_signing.py::test_live_signed_vehicle_and_logger_through_a_corrupting_relay",
    "tests/telemetry/test_signing.py::"
    "test_over_a_20_percent_damaged_link_99_percent_of_200_commands_acked_within_3_s_each_applied_once",
    "tests/telemetry/test_logger.py::test_socket_port_goes_away_and_comes_back",
    "tests/telemetry/test_logger.py::test_bytes_without_a_frame_for_5_s_suggest_checking_the_baud",
    "tests/telemetry/test_logger.py::test_no_ack_resends_then_exit_1",
    "tests/telemetry/test_logger.py::test_against_the_firmware_host_build",
    "tests/telemetry/test_logger.py::test_pty_closed_under_the_logger_survives_until_duration",
    "tests/telemetry/test_logger.py::"
    "test_key_with_an_unsigned_vehicle_warns_and_logs_nothing_and_the_uplink_is_signed",
    "tests/telemetry/test_logger.py::test_refused_setpoint_exit_1_but_logs_for_duration",
    "tests/telemetry/test_logger.py::test_live_pty_setpoint_arm_every_frame_tlog_and_replay",
    "tests/telemetry/test_logger.py::test_damaged_stream_keeps_every_intact_frame_and_counts",
    "tests/telemetry/test_logger.py::test_sighup_ends_like_sigterm_with_the_summary",
    "tests/telemetry/test_logger.py::test_sigkill_leaves_only_complete_lines",
)


def is_slow(nodeid: str) -> bool:
    for entry in SLOW:
        if entry.endswith("/"):
            if nodeid.startswith(entry):
                return True
        elif "::" in entry:
            if nodeid == entry or nodeid.startswith(entry + "["):
                return True
        elif nodeid.startswith(entry + "::"):
            return True
    return False


@pytest.hookimpl(tryfirst=True)          # before -m deselects by marker
def pytest_collection_modifyitems(config, items):
    for item in items:
        if is_slow(item.nodeid):
            item.add_marker(pytest.mark.slow)

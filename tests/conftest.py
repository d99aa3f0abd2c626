import os
from pathlib import Path

# One BLAS thread per test process: the suite runs on two xdist workers, and OpenBLAS's own
# threads on top of them oversubscribe the cores (a solve then takes several times as long).
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

import gustctl as g  # noqa: E402

#: The longer tests (seconds each: rendered reports, MPC, subprocesses, a Dask cluster, signals,
#: and the few wall-clock checks), by node id or its beginning. They are marked ``slow``: the
#: README's ``python -m pytest -q`` leaves them out (pyproject's ``-m "not slow"``), ``.ci/run``
#: runs them in a second pass (``python -m pytest -q -m slow``). A test that needs a module
#: fixture shared with others is listed with all of them, so that the fixture is built in one pass.
SLOW = (
    # reports drawn from a study run (module fixtures stored, regenerated, results_dir, ranked)
    "tests/test_report.py::test_run_writes_both_formats",
    "tests/test_report.py::test_a_run_writes_its_report_into_its_folder",
    "tests/test_report.py::test_a_report_is_current_until_what_it_shows_changes",
    "tests/test_report.py::test_html_is_self_contained_and_escapes_user_strings",
    "tests/test_report.py::test_html_in_headless_chromium",
    "tests/test_report.py::test_pdf_pages_numbers_scores_and_vector_figures",
    "tests/test_report.py::test_two_reports_of_one_folder_at_once_both_succeed",
    "tests/test_report.py::test_cli_report_regenerates_from_stored_results",
    "tests/test_report.py::test_missing_trajectory_is_noted_not_fatal",
    "tests/test_report.py::test_cli_report_malformed_results_content_is_one_line",
    "tests/test_report.py::test_cli_report_unwritable_output_is_one_line_and_writes_nothing",
    "tests/test_report.py::test_parallel_pdf_failure_surfaces_in_the_caller",
    "tests/test_report.py::test_ranking_follows_the_rank_within_one_hardware_and_flags_the_misses",
    "tests/test_report.py::test_summary_names_the_winner_the_runner_up_and_what_the_others_miss",
    "tests/test_report.py::test_every_figure_fits_its_box_and_no_label_covers_another",
    "tests/test_report.py::test_html_at_1400_px_fits_its_boxes_with_sharp_figures",
    "tests/test_report.py::test_new_kinds_on_results_without_trajectories_or_turbulence",
    "tests/test_report_kinds.py::",
    "tests/test_examples.py::",
    "tests/test_report.py::test_every_setting_needed_to_reproduce_a_row_is_shown",
    "tests/test_report.py::test_frontier_and_every_versus_axis_render",
    "tests/test_study_truth.py::test_a_report_with_truth_figures_renders_html_and_pdf",
    "tests/test_study_truth.py::test_turbulence_realisations_come_from_the_seeds_and_reproduce",
    # runs in other processes, a Dask cluster, signals; and the wall-clock checks
    "tests/test_study.py::test_signal_midway_saves_what_finished_and_resumes",
    "tests/test_study.py::test_two_runs_into_one_folder_wait_for_each_other",
    "tests/test_study.py::test_dask_local_cluster_matches_serial",
    "tests/test_study.py::test_unreachable_scheduler_fails_fast",
    "tests/test_study.py::test_huge_grid_is_refused_before_it_is_expanded",
    "tests/test_study.py::test_every_run_is_at_least_its_matched_bound",
    "tests/test_study.py::test_frontier_runs_from_the_fixed_to_the_free_end",
    "tests/test_study.py::test_the_p_bound_agrees_with_an_independent_solver",
    "tests/test_cli_simulate.py::test_help_on_every_command",
    "tests/test_cli_simulate.py::test_usage_errors_from_a_subprocess_have_no_traceback",
    "tests/test_reliability.py::test_a_plugin_that_fails_to_load_is_one_line_once",
    "tests/test_reliability.py::test_a_plugin_that_hangs_interrupts_or_exits_fails_alone",
    "tests/test_reliability.py::test_an_edited_plugin_is_recomputed_and_recorded",
    "tests/test_study.py::test_harsh_controller_failure_is_one_failed_task",
    "tests/test_readme.py::test_readme_python_blocks_run_in_order",
    # whole studies and independent references (seconds each)
    "tests/test_study.py::test_a_study_run_with_stderr_to_a_file_writes_progress_lines",
    "tests/test_study.py::test_failing_case_is_recorded_and_others_complete",
    "tests/test_requirement.py::test_the_yardstick_agrees_with_an_independent_optimum_of_the_same_problem",
    "tests/test_hardware_value.py::test_two_rigs_that_differ_in_the_fourth_digit_stay_two_groups",
    "tests/test_hardware_value.py::test_a_study_with_every_actuator_effect_scores_each_run_against_its_own_yardstick",
    "tests/test_hardware_value.py::test_the_cli_takes_every_actuator_effect",
    "tests/test_actuator.py::test_the_simulation_integrates_the_lag_as_scipy_does",
    "tests/test_actuator.py::test_recorded_commands_replayed_through_an_independent_plant_give_the_lift",
    "tests/test_actuator.py::test_the_optimum_with_a_lag_matches_the_independent_reference",
    # MPC and other long closed loops
    "tests/test_mpc.py::test_full_preview_reproduces_the_sampled_optimum",
    "tests/test_mpc.py::test_noisy_probe_and_sensors_are_seeded_and_bounded",
    "tests/test_mpc.py::test_batch_rows_equal_single_runs_with_their_seeds",
    "tests/test_mpc.py::test_delay_and_a_finite_horizon",
    "tests/test_mpc.py::test_a_free_end_costs_less_and_leaves_the_reference",
    "tests/test_mpc_preview.py::",
    "tests/test_mpc_realtime.py::test_a_plan_every_few_samples_costs_what_a_plan_every_sample_does",
    "tests/test_mpc_realtime.py::test_a_user_estimator_is_used_and_the_built_in_one_is_its_model",
    "tests/test_controllers.py::test_check_controller_passes_on_every_builtin[mpc]",
    "tests/test_controllers.py::test_lqr_regulates_lift_and_rejects_noise_better_than_high_gain_proportional",
    "tests/test_closedloop.py::test_high_gain_continuous_loop_matches_an_implicit_reference[0.5]",
    # estimators: every recorded J, and the extended filter's closed loops
    "tests/test_estimators.py::test_kalman_reproduces_every_j_recorded_before",
    "tests/test_estimators.py::test_ekf_behind_lqr_estimates_the_gust_far_better_than_the_linear_filter",
    "tests/test_estimators.py::test_ekf_behind_lqr_within_twice_the_linear_filters_j",
    "tests/test_estimators.py::test_ekf_behind_tvlqr_within_twice_the_linear_filters_j",
    "tests/test_estimators.py::test_ekf_within_twice_the_linear_filters_j_on_a_milder_gust",
    "tests/test_estimators.py::test_lqr_and_tvlqr_conform_with_the_ekf",
    "tests/test_estimators.py::test_batch_rows_equal_single_runs_with_their_seeds[lqr:estimator=ekf]",
)


def pytest_collection_modifyitems(config, items):
    """Mark the SLOW tests; leave them out unless asked for (``-m slow``, any ``-m``, or a test
    named by its node id)."""
    whole = all(Path(a).resolve() == config.rootpath / "tests" for a in config.args)
    if whole and not config.getoption("keyword"):
        stale = [entry for entry in SLOW if not any(item.nodeid.startswith(entry) for item in items)]
        if stale:   # a renamed test would silently move back into the default run
            raise pytest.UsageError(f"tests/conftest.py SLOW names no test: {', '.join(stale)}")
    slow = []
    for item in items:
        if item.nodeid.startswith(SLOW) or item.get_closest_marker("slow"):
            item.add_marker(pytest.mark.slow)
            slow.append(item)
    if config.getoption("markexpr") or any("::" in str(a) for a in config.args):
        return
    if slow:
        chosen = set(map(id, slow))
        config.hook.pytest_deselected(items=slow)
        items[:] = [item for item in items if id(item) not in chosen]


@pytest.fixture(scope="session")
def params():
    return g.xu2022()


def paper_plant(gust_ratio=1.25, width_chords=3.0, pitch_axis=0.25, profile="sine-squared", **opts):
    return g.case_plant(gust_ratio, width_chords, pitch_axis, profile, **opts)


@pytest.fixture
def rng():
    return np.random.default_rng(20221)

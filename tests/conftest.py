import os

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
    "tests/test_report.py::test_ranking_uses_the_gap_within_one_hardware_and_hides_no_winner",
    "tests/test_report.py::test_summary_names_the_best_controller_and_its_margin",
    "tests/test_report.py::test_every_setting_needed_to_reproduce_a_row_is_shown",
    "tests/test_report.py::test_frontier_and_every_versus_axis_render",
    "tests/test_report.py::test_old_results_keep_the_old_marks_and_say_why_nothing_is_ranked",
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
    "tests/test_readme.py::test_readme_python_blocks_run_in_order",
    # MPC and other long closed loops
    "tests/test_mpc.py::test_full_preview_reproduces_the_sampled_optimum",
    "tests/test_mpc.py::test_noisy_probe_and_sensors_are_seeded_and_bounded",
    "tests/test_mpc.py::test_batch_rows_equal_single_runs_with_their_seeds",
    "tests/test_mpc.py::test_delay_and_a_finite_horizon",
    "tests/test_mpc.py::test_a_free_end_costs_less_and_leaves_the_reference",
    "tests/test_mpc_preview.py::",
    "tests/test_controllers.py::test_check_controller_passes_on_every_builtin[mpc]",
    "tests/test_controllers.py::test_lqr_regulates_lift_and_rejects_noise_better_than_high_gain_proportional",
    "tests/test_closedloop.py::test_high_gain_continuous_loop_matches_an_implicit_reference[0.5]",
)


def pytest_collection_modifyitems(config, items):
    """Mark the SLOW tests; leave them out unless asked for (``-m slow``, any ``-m``, or a test
    named by its node id)."""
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

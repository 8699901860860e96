"""Tests of the problem names, their severity and the shared problem log."""

from riss_kfpci.core.problems import Problem, PROBLEM_MEMORY_S, ProblemLog, Severity

NS = 1_000_000_000


def test_names_are_unique_and_lower_case():
    names = [problem.value for problem in Problem]
    assert len(set(names)) == len(names)
    assert all(name == name.lower() and ' ' not in name for name in names)


def test_severities():
    assert Problem.IMU_TOPIC_SILENT.severity is Severity.ERROR
    assert Problem.NON_FINITE_SOLUTION.severity is Severity.ERROR
    assert Problem.UNKNOWN_FIX_COVARIANCE.severity is Severity.NOTE
    assert Problem.GPS_FIX_REJECTED_BY_GATE.severity is Severity.WARN


def test_counts_accumulate_and_recent_ones_expire():
    log = ProblemLog()
    log.report(Problem.NON_FINITE_GYRO, 1 * NS)
    log.report(Problem.NON_FINITE_GYRO, 2 * NS)
    log.report(Problem.STALE_GNSS, 3 * NS)
    assert log.named_counts() == {'non_finite_gyro': 2, 'stale_gnss': 1}
    assert log.recent(3 * NS) == (Problem.NON_FINITE_GYRO, Problem.STALE_GNSS)
    late = int((2.0 + PROBLEM_MEMORY_S) * NS)
    assert log.recent(late) == (Problem.NON_FINITE_GYRO, Problem.STALE_GNSS)
    assert log.recent(late + 1) == (Problem.STALE_GNSS,)
    assert log.recent(None) == (Problem.NON_FINITE_GYRO, Problem.STALE_GNSS)


def test_a_problem_stamped_ahead_of_now_is_recent():
    log = ProblemLog()
    log.report(Problem.FUTURE_GNSS, 3600 * NS)
    assert log.recent(0) == (Problem.FUTURE_GNSS,)


def test_forget_recent_keeps_the_counts():
    log = ProblemLog()
    log.report(Problem.GYRO_GAP, NS)
    log.forget_recent()
    assert log.recent(NS) == ()
    assert log.named_counts() == {'gyro_gap': 1}

import numpy as np
import pytest

from rcm_cosim.app.metrics import errors, summarise


def test_closed_form_errors():
    # tool along z through (0, 0, 0); RCM 3 mm off the line; tip 4 mm off the desired point
    n = 5
    p_tip = np.zeros((n, 3))
    u = np.tile([0.0, 0.0, 2.0], (n, 1))  # not unit: the distance must not depend on its length
    p_des = np.tile([0.004, 0.0, 0.0], (n, 1))
    p_rcm = np.tile([0.0, 0.003, 0.2], (n, 1))
    e_traj, e_rcm = errors(p_tip, u, p_des, p_rcm)
    np.testing.assert_allclose(e_traj, 0.004)
    np.testing.assert_allclose(e_rcm, 0.003)
    m = summarise(e_traj, e_rcm)
    assert m.rmse_traj_mm == pytest.approx(4.0) and m.max_rcm_mm == pytest.approx(3.0)


def test_rmse_and_max_of_a_sine():
    t = np.linspace(0, 1, 100001)
    e = 0.002 * np.abs(np.sin(2 * np.pi * t))
    m = summarise(e, 0.5 * e)
    assert m.rmse_traj_mm == pytest.approx(2.0 / np.sqrt(2), rel=1e-4)
    assert m.max_rcm_mm == pytest.approx(1.0, rel=1e-6)


@pytest.mark.parametrize("bad", [np.array([]), np.array([np.nan])], ids=["empty", "nan"])
def test_bad_samples_raise(bad):
    with pytest.raises(ValueError, match="metrics"):
        summarise(bad, bad)


# -- running metrics (chunk by chunk, exact sums) ---------------------------------------------------------

import math  # noqa: E402

from rcm_cosim.app.metrics import ExactSum, RunningErrors  # noqa: E402
from rcm_cosim.cosim.recording import Recording  # noqa: E402


def test_exact_sum_is_correctly_rounded():
    # math.fsum (Shewchuk) is the independent oracle: both give the correctly rounded sum
    rng = np.random.default_rng(7)
    v = rng.normal(size=50_000) * 10.0 ** rng.integers(-300, 300, size=50_000)
    v = np.concatenate([v, [1e308, -1e308, 5e-324, 0.0, -0.0, 1.0, 1e-16, -1.0]])
    s = ExactSum()
    for chunk in np.array_split(v, 37):
        s.add(chunk)
    assert s.value == math.fsum(v.tolist())
    big = ExactSum()
    big.add(np.full(3_000_000, 0.1))  # more values than one exactly-summed block
    assert big.value == math.fsum([0.1] * 3_000_000)


def test_running_errors_over_chunks_equal_the_whole_array():
    rng = np.random.default_rng(1)
    e_traj, e_rcm = np.abs(rng.normal(size=(2, 20_001))) * 1e-3
    run = RunningErrors()
    for a, b in zip(np.array_split(e_traj, 13), np.array_split(e_rcm, 13)):
        run.add(a, b)
    m, ref = run.metrics(), summarise(e_traj, e_rcm)
    assert run.count == 20_001
    assert m.max_traj_mm == ref.max_traj_mm and m.max_rcm_mm == ref.max_rcm_mm
    assert m.rmse_traj_mm == pytest.approx(ref.rmse_traj_mm, rel=1e-14)
    assert m.rmse_traj_mm == float(np.sqrt(math.fsum((e_traj**2).tolist()) / e_traj.size) * 1e3)
    assert m.rmse_rcm_mm == pytest.approx(ref.rmse_rcm_mm, rel=1e-14)


def test_running_errors_as_a_recording_observer(tmp_path):
    # a recording that keeps 100 of 5000 rows: the observer still sees every row
    names = [f"{b}[{i}]" for b in RunningErrors.SIGNALS for i in (1, 2, 3)]
    run = RunningErrors()
    rec = Recording(names, path=tmp_path / "s.csv", keep_rows=100, chunk_rows=64, observers=[run])
    rng = np.random.default_rng(2)
    rows = rng.normal(size=(5000, 12)) * 0.01
    for k, r in enumerate(rows):
        rec.append(k * 1e-3, r)
    rec.close()
    assert not rec.complete
    ref = summarise(*errors(rows[:, 0:3], rows[:, 3:6], rows[:, 6:9], rows[:, 9:12]))
    m = run.metrics()
    assert m.max_traj_mm == ref.max_traj_mm and m.max_rcm_mm == ref.max_rcm_mm
    assert m.rmse_traj_mm == pytest.approx(ref.rmse_traj_mm, rel=1e-14)
    assert m.rmse_rcm_mm == pytest.approx(ref.rmse_rcm_mm, rel=1e-14)


@pytest.mark.parametrize("bad", [np.array([]), np.array([np.nan]), np.array([1.0, np.inf])],
                         ids=["empty", "nan", "inf"])
def test_running_errors_refuse_what_summarise_refuses(bad):
    run = RunningErrors()
    run.add(bad, np.zeros(bad.size))
    with pytest.raises(ValueError, match="metrics: (no samples|errors contain NaN)"):
        run.metrics()


from rcm_cosim.app.metrics import RunningForce, summarise_force  # noqa: E402


def test_wall_force_peak_and_rms_closed_form_and_running(tmp_path):
    """Peak and RMS of the wall force: a sampled sine's RMS is A/sqrt(2) over whole periods; the running
    observer over a recording that keeps 100 of 4000 rows gives the same (exact sums: math.fsum)."""
    t = np.arange(4000) / 4000.0
    f = 2.0 + 0.5 * np.sin(2 * np.pi * 8 * t)  # N; mean 2, amplitude 0.5
    m = summarise_force(f)
    assert m.peak_wall_force_n == pytest.approx(2.5, rel=1e-12)
    assert m.rms_wall_force_n == pytest.approx(math.sqrt(4.0 + 0.125), rel=1e-12)
    run = RunningForce()
    rec = Recording([RunningForce.SIGNAL], path=tmp_path / "s.csv", keep_rows=100, chunk_rows=64, observers=[run])
    for k, v in enumerate(f):
        rec.append(k * 1e-3, [v])
    rec.close()
    assert not rec.complete
    got = run.metrics()
    assert run.count == 4000 and got.peak_wall_force_n == m.peak_wall_force_n
    assert got.rms_wall_force_n == float(np.sqrt(math.fsum((f**2).tolist()) / f.size))
    assert got.as_dict() == pytest.approx(m.as_dict(), rel=1e-14)


@pytest.mark.parametrize("bad", [np.array([]), np.array([np.nan]), np.array([1.0, np.inf])],
                         ids=["empty", "nan", "inf"])
def test_wall_force_metrics_refuse_no_sample_and_non_finite(bad):
    with pytest.raises(ValueError, match="metrics: (no wall-force samples|the wall force contains NaN)"):
        summarise_force(bad)
    run = RunningForce()
    run.add(bad)
    with pytest.raises(ValueError, match="metrics: (no wall-force samples|the wall force contains NaN)"):
        run.metrics()

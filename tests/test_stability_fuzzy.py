"""Linear view and gain bound of the adaptive fuzzy compensator (rcm_cosim.stability.fuzzy)."""

import math

import control as ct
import numpy as np
import pytest

from rcm_cosim.laws import fuzzy as fz
from rcm_cosim.laws import mpc
from rcm_cosim.stability import fuzzy as sf
from rcm_cosim.stability import models
from joint_oracle import joint_model_from_table  # tests/joint_oracle.py (tests/ is on sys.path)

WIDE = np.tile(np.array([[-1e3, 1e3]] * 4), (3, 1, 1))  # memberships ~flat: frozen basis


def _fp(dt, P=(1.0, 0.0), gamma=10.0, ranges=WIDE, M=1e9):
    return fz.FuzzyParams(dt=dt, ranges=ranges, gamma=gamma, M_theta=M, P=P, n_sets=3, gain_cap=math.inf)


@pytest.mark.parametrize("P", [(1.0, 0.0), (1.0, 0.05), (2.0, 0.01)], ids=["Pe", "Pe+Pde", "Pe2+Pde"])
@pytest.mark.parametrize("dt", [0.001, 0.01], ids=["1ms", "10ms"])
def test_nominal_gamma_limit_equals_jury_bound(dt, P):
    g = mpc.gains(mpc.MPCParams(dt=dt, q=(1e3,) * 3, r=(1.0,) * 3))
    fp = _fp(dt, P)
    got = sf.gamma_limit(g, fp, axis=1, rel_tol=1e-9)
    assert got == pytest.approx(fz.gamma_bound(fp, g.k_axis[1]), rel=1e-6)


def test_linear_view_matches_the_compensator_with_frozen_basis():
    dt = 0.001
    fp = _fp(dt, P=(1.0, 0.02), gamma=50.0)
    comp = fz.FuzzyCompensator(fp)
    rng = np.random.default_rng(7)
    e = np.cumsum(rng.normal(scale=1e-4, size=200))
    Xd = np.zeros(3)
    out, x_prev = [], 0.0
    for k, ek in enumerate(e):
        x = -ek  # e = X_d - X
        X = np.array([0.0, x, 0.0])
        dX = np.array([0.0, (x - x_prev) / dt, 0.0])
        out.append(comp.step(k * dt, {"X_d": Xd, "dX_d": np.zeros(3), "X": X, "dX": dX})[1])
        x_prev = x
    z0 = np.zeros(4)
    xi2 = float(sf.xi_norm2(fp, 1, z0)[0])
    C = sf.compensator(fp, (1,), xi2)
    lin = ct.forced_response(C, T=dt * np.arange(e.size), U=e).outputs.reshape(-1)
    # first sample: the compensator's de uses x_prev = 0 like the linear model's zero initial state
    assert np.array(out) == pytest.approx(lin, rel=1e-6, abs=1e-12)


def test_servo_and_delay_shrink_the_bound():
    from rcm_cosim.model import lwr4plus
    from rcm_cosim.model import robot as rb
    from rcm_cosim.stability import servo as sv

    dt = 0.001
    # q/r = 600: the MPC alone meets 6 dB / 45 deg on its gain, phase and disk margins (q/r = 1200 misses the disk's)
    g = mpc.gains(mpc.MPCParams(dt=dt, q=(0.3,) * 3, r=(5e-4,) * 3))
    arm = sv.servo_model(joint_model_from_table(np.array(lwr4plus.LWR4PLUS.q_start)), rb.load())
    srv = arm.discrete(dt, "xy", (1,))
    fp = _fp(dt)
    nominal = sf.gamma_limit(g, fp, 1)
    real = sf.gamma_limit(g, fp, 1, delay=1, servo=srv)
    assert 0 < real < 1e-2 * nominal
    # just below / above the bound: stable / unstable
    assert models.is_stable(sf.build(g, fp, (1,), 1, srv, gamma=0.99 * real))
    assert not models.is_stable(sf.build(g, fp, (1,), 1, srv, gamma=1.01 * real))
    safe = sf.gamma_for_margins(g, fp, 1, 1, srv)
    assert 0 < safe < real


def test_adapted_gain_equals_linear_view_with_frozen_basis():
    dt = 0.01
    g = mpc.gains(mpc.MPCParams(dt=dt, q=(100.0,) * 3, r=(1.0,) * 3))
    fp = _fp(dt, gamma=200.0)
    r = sf.adapted_gain(g, fp, 1, 0.5, 0.002, np.zeros(3), delay=1, periods=30)
    assert r.gain_db == pytest.approx(r.gain_db_linear, abs=0.05)
    assert r.gain_db < r.gain_db_mpc - 1.0  # integral action helps at 0.5 Hz


def test_bad_inputs():
    fp = _fp(0.001)
    with pytest.raises(ValueError, match="xi_norm2"):
        sf.compensator(fp, (1,), 0.0)
    g = mpc.gains(mpc.MPCParams(dt=0.01, q=(1.0,) * 3, r=(1.0,) * 3))
    with pytest.raises(ValueError, match="differs"):
        sf.build(g, fp)

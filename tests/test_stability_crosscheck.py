"""Predicted against co-simulated disturbance gain, short version (rcm_cosim.stability.crosscheck)."""

import math

import numpy as np
import pytest

from rcm_cosim import scenario as sc
from rcm_cosim.stability import crosscheck as cc


def test_case_fields():
    s = cc.case(sc.load("experiment-two-sine"), frequency_hz=0.3, amplitude=0.001, axis="z", settle=2.0, periods=3)
    assert s.controller.kind == "mpc"
    assert s.disturbance.kind == "paper"
    assert s.disturbance.amplitude == (0.0, 0.0, 0.001)
    assert s.trajectory.kind == "hold"
    assert s.stop_time == pytest.approx(12.0)
    with pytest.raises(ValueError, match="axis"):
        cc.case(sc.load("experiment-two-sine"), axis="w")


def test_fuzzy_crosscheck_within_one_db():
    # the ideal arm: the plant the analysis linearises (the realistic one is issue 11's point 5)
    s = sc.replace(sc.load("experiment-two-sine"), **{"plant.profile": "ideal"})
    plain = cc.crosscheck(s, settle=1.5, periods=2)
    c = cc.crosscheck_fuzzy(s, settle=1.5, periods=2)
    assert abs(plain.measured_db - plain.predicted_db) < 1.0, plain
    assert math.isfinite(c.predicted_db), "linear view of the compensator unstable"
    assert abs(c.measured_db - c.predicted_db) < 1.0, c
    # the compensator helps: below the MPC-only gain
    assert c.measured_db < plain.measured_db - 3.0


def test_critical_scale_bisects_the_spectral_radius():
    # rho(c) = c / 3: the limit is c* = 3
    assert cc._critical_scale(lambda c: c / 3.0, np.ones(3)) == pytest.approx(3.0, rel=1e-6)
    with pytest.raises(ValueError, match="already unstable"):
        cc._critical_scale(lambda c: 2.0, np.ones(3))

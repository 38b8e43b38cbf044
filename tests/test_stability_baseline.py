"""The decoupled baseline's linearised loop: its gain matrix, its stability limit against closed forms (a
stiff arm) and against the co-simulation (the real arm)."""

import math
from types import SimpleNamespace

import numpy as np
import pytest

from rcm_cosim.app import closedloop
from rcm_cosim.model import robot as robot_mod
from rcm_cosim import scenario
from rcm_cosim.cosim.fmu import CosimError
from rcm_cosim.laws.decoupled import DecoupledGains
from rcm_cosim.stability import baseline, servo

P_RCM = (0.5, 0.0, 0.2)


@pytest.fixture(scope="module")
def setup():
    # the ideal arm: the plant this analysis linearises (the realistic one is issue 11's point 5)
    s = scenario.replace(scenario.load("experiment-one-sine"), **{"plant.profile": "ideal"})
    robot = robot_mod.load(s.tool_length)
    return s, robot, closedloop.start_configuration(s, robot)


@pytest.mark.parametrize("k_tip,k_rcm", [(10.0, 30.0), (20.0, 20.0), (35.0, 5.0)],
                         ids=["rcm-fast", "equal", "tip-fast"])
def test_feedback_matrix_has_the_task_gains_as_eigenvalues(setup, k_tip, k_rcm):
    # without the joint-limit term: 3 tip directions at k_tip, 2 RCM directions at k_rcm, 2 self-motions at 0
    _, robot, q0 = setup
    G = baseline.feedback_matrix(robot, q0, P_RCM, DecoupledGains(k_tip=k_tip, k_rcm=k_rcm, k_null=0.0))
    ev = np.sort(np.linalg.eigvals(G).real)
    np.testing.assert_allclose(ev, np.sort([0.0, 0.0, k_tip, k_tip, k_tip, k_rcm, k_rcm]), atol=1e-5)


def stiff_arm(w=2 * math.pi * 3000.0, zeta=0.9):
    """Joint model of a servo far faster than the sample rate: q follows q_ref almost at once."""
    Z, I = np.zeros((7, 7)), np.eye(7)
    A = np.block([[Z, I], [-w * w * I, -2 * zeta * w * I]])
    B = np.block([[Z, Z], [w * w * I, 2 * zeta * w * I]])
    return SimpleNamespace(A=A, B=B)


def integrator_limit(dt, beta, delay):
    """Largest a = c k for which the scalar sampled loop of one task direction is stable.

    With a servo that settles within the sample, q(k+1) = q_ref + beta qd_ref of the applied command
    (beta = D/K: the velocity reference's lead). Per direction, with qd(k) = -a x(k) and
    q_ref(k) = q_ref(k-1) + dt qd(k):
    no delay: x(k+1) = (1 - a (dt + beta)) x(k) + a beta x(k-1);
    delay:    x(k+1) = x(k) - a (dt + beta) x(k-1) + a beta x(k-2).
    """
    def rho(a):
        coeffs = [1.0, -1.0, a * (dt + beta), -a * beta] if delay else [1.0, -(1.0 - a * (dt + beta)), -a * beta]
        return max(abs(np.roots(coeffs)))

    lo, hi = 1.0, 1e5
    for _ in range(200):
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if rho(mid) < 1.0 else (lo, mid)
    return lo


@pytest.mark.parametrize("delay", [False, True], ids=["no-delay", "delay"])
def test_critical_factor_of_a_stiff_arm_is_the_integrators_limit(setup, delay):
    _, robot, q0 = setup
    dt, k, w, zeta = 1e-3, 20.0, 2 * math.pi * 3000.0, 0.9
    c = baseline.critical_factor(stiff_arm(w, zeta), robot, q0, P_RCM, DecoupledGains(k_tip=k, k_rcm=k, k_null=0.1),
                                 dt, delay, "both")
    assert c * k == pytest.approx(integrator_limit(dt, 2 * zeta / w, delay), rel=0.01)


def test_unknown_channel_is_refused(setup):
    _, robot, q0 = setup
    with pytest.raises(ValueError, match="channel"):
        baseline.critical_factor(stiff_arm(), robot, q0, P_RCM, DecoupledGains(), 1e-3, True, "elbow")


def _run(s, k_rcm):
    run = scenario.replace(s, **{"controller.kind": "decoupled", "run.stop_time": 4.0,
                                 "controller.servo_feedforward": False,
                                 "controller.decoupled": {**s.controller.decoupled, "k_rcm": k_rcm}})
    try:
        return closedloop.simulate(run, progress=False).metrics.max_rcm_mm
    except CosimError:  # the arm left the workspace: diverged
        return math.inf


def test_rcm_channel_limit_matches_the_cosimulation(setup):
    s, _, _ = setup
    srv = servo.from_scenario(s)
    gains = DecoupledGains(**s.controller.decoupled)
    c = baseline.critical_factor(srv.joint, robot_mod.load(s.tool_length), srv.joint.q0, s.rcm_point, gains,
                                 s.controller.dt, s.controller.delay, "rcm")
    assert 1.0 < c < 3.0  # the packaged gains are inside the limit, and it is near enough to test
    assert _run(s, 0.8 * c * gains.k_rcm) < 0.1
    assert _run(s, 1.2 * c * gains.k_rcm) > 10.0

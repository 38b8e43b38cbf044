"""Tests of rcm_cosim.model.robot: FK against the DH chain, Jacobians against finite differences."""

import numpy as np
import pinocchio as pin
import pytest

from rcm_cosim.model import lwr4plus
from rcm_cosim.model import robot as R

SEED = 7
N_CASES = 6
H_FD = 1e-6  # rad, central differences


def random_q(seed):
    rng = np.random.default_rng(seed)
    arm = lwr4plus.LWR4PLUS
    return rng.uniform(0.95 * arm.column("q_min"), 0.95 * arm.column("q_max"))


CASES = [pytest.param(SEED + i, id=f"q{i}") for i in range(N_CASES)] + [pytest.param(None, id="q_start")]


def case_q(seed):
    return np.array(lwr4plus.LWR4PLUS.q_start) if seed is None else random_q(seed)


def dh_flange(q):
    """Flange pose from the parameter table's own DH transforms (independent of the URDF/Pinocchio)."""
    T = np.eye(4)
    for link, qi in zip(lwr4plus.LWR4PLUS.links, q):
        T = T @ lwr4plus.dh_transform(link, qi)
    return T


def rotation_log(Rm):
    """Rotation vector of a rotation matrix (small angles are enough here)."""
    c = np.clip(0.5 * (np.trace(Rm) - 1.0), -1.0, 1.0)
    ang = np.arccos(c)
    w = 0.5 * np.array([Rm[2, 1] - Rm[1, 2], Rm[0, 2] - Rm[2, 0], Rm[1, 0] - Rm[0, 1]])
    return w if ang < 1e-12 else w * ang / np.sin(ang)


def fd(f, q, h=H_FD):
    cols = []
    for i in range(len(q)):
        dq = np.zeros(len(q))
        dq[i] = h
        cols.append((f(q + dq) - f(q - dq)) / (2 * h))
    return np.array(cols).T


@pytest.mark.parametrize("seed", CASES)
def test_fk_matches_dh_chain(rb, data, seed):
    q = case_q(seed)
    T = dh_flange(q)
    k = R.kinematics(rb, data, q, jacobians=False)
    np.testing.assert_allclose(k.p_flange, T[:3, 3], atol=1e-12)
    np.testing.assert_allclose(k.R_flange, T[:3, :3], atol=1e-12)
    l = rb.tool_length
    np.testing.assert_allclose(k.p_tip, T[:3, 3] + l * T[:3, 2], atol=1e-12)
    np.testing.assert_allclose(k.u, -T[:3, 2], atol=1e-12)
    assert abs(np.linalg.norm(k.p_tip - k.p_flange) - l) < 1e-12
    assert abs(np.linalg.norm(k.u) - 1.0) < 1e-12


def test_forward_and_tool_length():
    rb2 = R.load(tool_length=0.2)
    d2 = rb2.new_data()
    q = random_q(1)
    p_f, R_f, p_t, u = R.forward(rb2, d2, q)
    np.testing.assert_allclose(p_t, p_f - 0.2 * u, atol=1e-12)
    np.testing.assert_allclose(u, -R_f[:, 2], atol=1e-15)
    assert rb2.tool_length == 0.2


@pytest.mark.parametrize("seed", CASES)
def test_flange_and_tip_jacobians_fd(rb, data, seed):
    q = case_q(seed)
    k = R.kinematics(rb, data, q)
    pos_f = lambda x: R.forward(rb, data, x)[0]
    pos_t = lambda x: R.forward(rb, data, x)[2]
    axis = lambda x: R.forward(rb, data, x)[3]
    np.testing.assert_allclose(k.J_flange[:3], fd(pos_f, q), atol=1e-8)
    np.testing.assert_allclose(k.J_tip[:3], fd(pos_t, q), atol=1e-8)
    np.testing.assert_allclose(k.J_axis, fd(axis, q), atol=1e-8)
    # angular part: rotation vector of R(q + h e_i) R(q - h e_i)^T over 2h
    R0 = lambda x: R.forward(rb, data, x)[1]
    Jw = np.array([rotation_log(R0(q + H_FD * e) @ R0(q - H_FD * e).T) / (2 * H_FD) for e in np.eye(7)]).T
    np.testing.assert_allclose(k.J_flange[3:], Jw, atol=1e-8)
    np.testing.assert_allclose(k.J_tip[3:], k.J_flange[3:], atol=1e-14)


@pytest.mark.parametrize("seed", CASES)
@pytest.mark.parametrize("offset", [0.0, 0.004], ids=["on_line", "off_line_4mm"])
def test_rcm_point_and_jacobian_fd(rb, data, seed, offset):
    q = case_q(seed)
    k = R.kinematics(rb, data, q)
    # trocar 0.12 m from the tip along the shaft, optionally displaced across it
    side = R.perp_basis(k.u)[0]
    p_rcm = k.p_tip + 0.12 * k.u + offset * side
    rs = R.rcm_state(k, p_rcm)
    assert abs(rs.depth - 0.12) < 1e-12
    # independent oracle: point-to-line distance by the cross product
    assert abs(rs.distance - np.linalg.norm(np.cross(p_rcm - k.p_tip, k.u))) < 1e-12
    assert abs(rs.error @ k.u) < 1e-12
    np.testing.assert_allclose(rs.p_line + rs.error, p_rcm, atol=1e-14)

    def p_line(x):
        return R.rcm_state(R.kinematics(rb, data, x, jacobians=False), p_rcm).p_line

    np.testing.assert_allclose(R.rcm_jacobian(k, p_rcm), fd(p_line, q), atol=1e-8)


@pytest.mark.parametrize("u", [[1, 0, 0], [0, 1, 0], [0, 0, 1], [0.6, 0, 0.8], [0.3, -0.5, 0.812404]],
                         ids=["x", "y", "z", "xz", "oblique"])
def test_perp_basis_orthonormal(u):
    u = np.asarray(u, float) / np.linalg.norm(u)
    B = R.perp_basis(u)
    np.testing.assert_allclose(B @ B.T, np.eye(2), atol=1e-14)
    np.testing.assert_allclose(B @ u, 0.0, atol=1e-14)


def test_cross_matches_numpy():
    rng = np.random.default_rng(3)
    for _ in range(20):
        a, b = rng.normal(size=3), rng.normal(size=3)
        np.testing.assert_allclose(R.cross(a, b), np.cross(a, b), atol=1e-14)
        np.testing.assert_allclose(R.skew(a) @ b, np.cross(a, b), atol=1e-14)


def test_limits_from_table(rb):
    arm = lwr4plus.LWR4PLUS
    np.testing.assert_array_equal(rb.q_min, arm.column("q_min"))
    np.testing.assert_array_equal(rb.q_max, arm.column("q_max"))
    np.testing.assert_array_equal(rb.qd_max, arm.column("qd_max"))
    # and the URDF carries the same limits
    np.testing.assert_allclose(rb.model.lowerPositionLimit, arm.column("q_min"), atol=1e-12)
    np.testing.assert_allclose(rb.model.upperPositionLimit, arm.column("q_max"), atol=1e-12)


@pytest.mark.parametrize("bad", [0.0, -0.1, float("nan"), float("inf"), "0.3"], ids=["zero", "neg", "nan", "inf", "str"])
def test_bad_tool_length(bad):
    with pytest.raises(ValueError, match="tool_length"):
        R.load(tool_length=bad)


@pytest.mark.parametrize("bad", [np.zeros(6), np.full(7, np.nan), np.zeros((7, 1))], ids=["short", "nan", "2d"])
def test_bad_q(rb, data, bad):
    with pytest.raises(ValueError, match="q"):
        R.kinematics(rb, data, bad)


def test_bad_rcm_point(rb, data):
    k = R.kinematics(rb, data, np.zeros(7))
    with pytest.raises(ValueError, match="p_rcm"):
        R.rcm_state(k, [0.0, np.nan, 0.0])


def test_missing_jacobians_are_reported(rb, data):
    k = R.kinematics(rb, data, np.zeros(7), jacobians=False)
    with pytest.raises(ValueError, match="jacobians=True"):
        R.rcm_jacobian(k, [0.5, 0.0, 0.2])
    with pytest.raises(ValueError, match="jacobians=True"):
        _ = k.J_axis


# ---------------------------------------------------------------- a Pinocchio model of any parameter set


def test_load_arm_of_the_nominal_table_equals_the_shipped_urdf():
    shipped, built = R.load(), R.load_arm(lwr4plus.LWR4PLUS)
    q = random_q(SEED)
    np.testing.assert_array_equal(R.mass_matrix(shipped, shipped.new_data(), q),
                                  R.mass_matrix(built, built.new_data(), q))
    np.testing.assert_array_equal(R.gravity_torque(shipped, shipped.new_data(), q),
                                  R.gravity_torque(built, built.new_data(), q))
    np.testing.assert_allclose(R.forward(built, built.new_data(), q)[2], R.forward(shipped, shipped.new_data(), q)[2],
                               atol=1e-14)


def test_load_arm_carries_the_plant_links():
    plant = lwr4plus.ELASTIC
    rob = R.load_arm(plant, tool_length=0.3)
    assert rob.tool_length == 0.3 and R.load_arm(plant).tool_length == plant.arm.tool_length
    for i, link in enumerate(plant.links, start=1):
        inertia = rob.model.inertias[i]
        assert inertia.mass == pytest.approx(link.mass, rel=1e-15)
        # Pinocchio's lever in joint frame i (= DH frame i-1 turned by q_i) maps back to DH frame i
        tail = lwr4plus.dh_transform(link, 0.0)
        np.testing.assert_allclose(tail[:3, :3].T @ (inertia.lever - tail[:3, 3]), link.com, atol=1e-15)
        np.testing.assert_allclose(tail[:3, :3].T @ inertia.inertia @ tail[:3, :3], link.inertia, atol=1e-15)
    with pytest.raises(ValueError, match="tool_length"):
        R.load_arm(plant, tool_length=-1.0)


def test_mass_matrix_is_symmetric_and_is_the_kinetic_energy():
    rob = R.load_arm(lwr4plus.ELASTIC)
    data = rob.new_data()
    q, qd = random_q(SEED + 1), np.random.default_rng(2).normal(size=7)
    M = R.mass_matrix(rob, data, q)
    np.testing.assert_array_equal(M, M.T)
    # independent: Pinocchio's kinetic energy from the joint velocities, 1/2 qd^T M qd
    assert 0.5 * qd @ M @ qd == pytest.approx(pin.computeKineticEnergy(rob.model, rob.new_data(), q, qd), rel=1e-12)

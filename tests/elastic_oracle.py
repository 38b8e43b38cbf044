"""Test oracle: the elastic-joint LWR4+ (the LWR4plusElastic FMU's model) from Pinocchio, independent of
the FMU's C.

The FMU takes its plant's links at run time as start values (``link_mass[i]``, ``link_com[k]``,
``link_inertia[k]``, interface of issue 11); here the same numbers are put into a Pinocchio model of the
shipped URDF (same kinematics), so Pinocchio's mass matrix, gravity torques and energies are computed by
another engine from the FMU's own parameter values. Frames: link i's centre of mass and its inertia
about the centre of mass are given in DH frame i (order xx, yy, zz, xy, xz, yz, as ``LWR_INERTIA``);
URDF link i's frame is DH frame i-1 turned by q_i (``lwr4plus.urdf_text``), so both are carried
through the tail of DH transform i, ``Tz(d_i) Tx(a_i) Rx(alpha_i)``.

Model of the FMU (Spong's reduced flexible-joint model, interface11.md), link units:

    M(q) qdd + C(q, qd) qd + g(q) = tau_J,   B thetadd + tau_J + tau_f(thetad) = tau_m,
    tau_J = K_J (theta - q) + D_J (thetad - qd).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
from scipy.linalg import eigh

from rcm_cosim.model import lwr4plus

NJ = lwr4plus.NJ


def vector(values: dict, name: str, n: int = NJ) -> np.ndarray:
    """``values[name[1]], ..., values[name[n]]`` as a float array (FMI array element names)."""
    return np.array([float(values[f"{name}[{i}]"]) for i in range(1, n + 1)])


def _tail(link) -> np.ndarray:
    """Tz(d) Tx(a) Rx(alpha) of a table link: URDF link frame -> DH frame i (4x4)."""
    if link.theta_offset != 0.0:
        raise ValueError("the oracle assumes DH theta offsets of 0 (as the table has)")
    return lwr4plus.dh_transform(link, 0.0)


def link_inertias(values: dict) -> list[pin.Inertia]:
    """The seven links' spatial inertias in URDF link frames, from FMU-style start values.

    Parameters
    ----------
    values : dict
        ``link_mass[1..7]`` (kg), ``link_com[1..21]`` (m, link by link, x y z in DH frame i),
        ``link_inertia[1..42]`` (kg m^2 about the centre of mass, link by link, xx yy zz xy xz yz).
    """
    mass = vector(values, "link_mass")
    com = vector(values, "link_com", 3 * NJ).reshape(NJ, 3)
    six = vector(values, "link_inertia", 6 * NJ).reshape(NJ, 6)
    out = []
    for i, link in enumerate(lwr4plus.LWR4PLUS.links):
        xx, yy, zz, xy, xz, yz = six[i]
        inertia = np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]])
        tail = _tail(link)
        rot, pos = tail[:3, :3], tail[:3, 3]
        out.append(pin.Inertia(float(mass[i]), rot @ com[i] + pos, rot @ inertia @ rot.T))
    return out


def table_values(arm=lwr4plus.LWR4PLUS) -> dict:
    """A parameter table's links as FMU-style start values (the nominal table by default)."""
    arrays = lwr4plus.c_arrays(arm)
    values = {}
    for name, key in (("link_mass", "LWR_MASS"), ("link_com", "LWR_COM"), ("link_inertia", "LWR_INERTIA")):
        for k, v in enumerate(np.ravel(arrays[key]), start=1):
            values[f"{name}[{k}]"] = float(v)
    return values


def plant_model(values: dict, gravity=lwr4plus.GRAVITY) -> pin.Model:
    """Pinocchio model of the shipped URDF with the links of ``values`` and the given gravity (m/s^2)."""
    model = pin.buildModelFromUrdf(str(lwr4plus.urdf_path()))
    for i, inertia in enumerate(link_inertias(values), start=1):
        model.inertias[i] = inertia
    model.gravity.linear[:] = np.asarray(gravity, dtype=float)
    return model


def mass_matrix(model: pin.Model, q) -> np.ndarray:
    """Link-side mass matrix M(q) (kg m^2), symmetric."""
    data = model.createData()
    M = pin.crba(model, data, np.asarray(q, dtype=float))
    return np.triu(M) + np.triu(M, 1).T


def gravity_torque(model: pin.Model, q) -> np.ndarray:
    """Generalised gravity g(q) (N m): the joint torque that holds the links still at q."""
    return np.array(pin.computeGeneralizedGravity(model, model.createData(), np.asarray(q, dtype=float)))


def static_deflection(model: pin.Model, q, joint_stiffness) -> np.ndarray:
    """theta - q at rest (rad): the springs carry the gravity torque, K_J (theta - q) = g(q)."""
    return gravity_torque(model, q) / np.asarray(joint_stiffness, dtype=float)


def locked_motor_frequencies(model: pin.Model, q, joint_stiffness) -> np.ndarray:
    """Natural frequencies (Hz, ascending) of the links on their springs with the motors held.

    The generalised eigenproblem ``K_J v = w^2 M(q) v`` (no damping, no gravity stiffness).
    """
    w2 = eigh(np.diag(np.asarray(joint_stiffness, dtype=float)), mass_matrix(model, q), eigvals_only=True)
    return np.sqrt(w2) / (2.0 * np.pi)


def locked_motor_eigenvalues(model: pin.Model, q, joint_stiffness, joint_damping) -> np.ndarray:
    """Eigenvalues (1/s) of the links about a rest point q with the motors held, gravity included.

    ``M dqdd = -(K_J + dg/dq) dq - D_J dqd``; at rest the Coriolis terms and the change of M^-1 drop
    out of the linearisation. dg/dq from Pinocchio's analytical gravity derivatives.
    """
    q = np.asarray(q, dtype=float)
    data = model.createData()
    dg = np.array(pin.computeGeneralizedGravityDerivatives(model, data, q))
    Minv = np.linalg.inv(mass_matrix(model, q))
    top = np.hstack([np.zeros((NJ, NJ)), np.eye(NJ)])
    bottom = np.hstack([-Minv @ (np.diag(joint_stiffness) + dg), -Minv @ np.diag(joint_damping)])
    return np.linalg.eigvals(np.vstack([top, bottom]))


def total_energy(model: pin.Model, q, qd, theta, thetad, rotor_inertia, joint_stiffness) -> np.ndarray:
    """Energy (J) of links, motors and joint springs along a trajectory (rows of q, qd, theta, thetad).

    Links: Pinocchio's kinetic and potential energy; motors ``1/2 thetad^T B thetad``; springs
    ``1/2 (theta - q)^T K_J (theta - q)``.
    """
    data = model.createData()
    B = np.asarray(rotor_inertia, dtype=float)
    K = np.asarray(joint_stiffness, dtype=float)
    out = []
    for a, b, c, d in zip(q, qd, theta, thetad):
        links = pin.computeKineticEnergy(model, data, a, b) + pin.computePotentialEnergy(model, data, a)
        out.append(links + 0.5 * np.sum(B * d * d) + 0.5 * np.sum(K * (c - a) ** 2))
    return np.array(out)

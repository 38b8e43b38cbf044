import numpy as np
import pytest

from rcm_cosim.blocks.reference import Reference, ReferenceBlock
from rcm_cosim.cosim.block import pack
from rcm_cosim.model.trajectory import Trajectory, path


def test_reference_block_adds_tissue_and_trocar_motion():
    traj = Trajectory(kind="sine")
    blk = ReferenceBlock("ref", 0.001, Reference(traj, (0.5, 0.0, 0.2)), moving=True)
    out = blk.step(1.0, {**pack("d_tissue", [0.0, 0.0, 0.01]), **pack("d_trocar", [0.0, 0.0, 0.003])})
    p, _ = path(traj, 1.0)
    np.testing.assert_allclose([out[f"p_des[{i}]"] for i in (1, 2, 3)], p + [0, 0, 0.01])
    np.testing.assert_allclose([out[f"p_rcm[{i}]"] for i in (1, 2, 3)], [0.5, 0.0, 0.203])


def test_static_reference_block():
    traj = Trajectory(kind="zigzag")
    blk = ReferenceBlock("ref", 0.001, Reference(traj, (0.5, 0.0, 0.2)))
    assert blk.input_names == ()
    out = blk.step(3.0, {})
    np.testing.assert_allclose([out[f"p_des[{i}]"] for i in (1, 2, 3)], path(traj, 3.0)[0])


def test_reference_array_path_equals_the_mapping_path():
    traj = Trajectory(kind="zigzag")
    for moving in (False, True):
        by_map = ReferenceBlock("ref", 0.001, Reference(traj, (0.5, 0.0, 0.2)), moving=moving)
        by_array = ReferenceBlock("ref", 0.001, Reference(traj, (0.5, 0.0, 0.2)), moving=moving)
        for k in range(0, 12000, 7):
            t = k * 1e-3
            u = np.array([1e-3 * np.sin(t), 0.0, 2e-3 * np.cos(t), 0.0, 1e-3 * t, -1e-4][:6 if moving else 0])
            y = by_map.compute(t, dict(zip(by_map.input_names, u.tolist())))
            assert [y[n] for n in by_map.output_names] == by_array.compute_array(t, u).tolist()


@pytest.mark.parametrize("kind", ["sine", "zigzag", "hold"])
def test_reference_block_follows_the_numpy_path(kind):
    """The block evaluates the path in C (the controllers' own); numpy's trajectory.path is the oracle,
    before, during and after the motion (m)."""
    traj = Trajectory(kind=kind)
    blk = ReferenceBlock("ref", 0.001, Reference(traj, (0.5, 0.0, 0.2)))
    for t in np.linspace(-0.5, traj.end_time + 1.0, 997):
        y = blk.compute_array(t, np.zeros(0))
        assert np.abs(y[:3] - path(traj, t)[0]).max() < 1e-12, t
        assert y[3:].tolist() == [0.5, 0.0, 0.2]

"""Exponential maps and forward kinematics (:mod:`detgn.data.expmap`)."""

import numpy as np
from scipy.spatial.transform import Rotation

from detgn.data.expmap import expmap_to_rotmat, forward_kinematics
from detgn.skeleton import skeleton


def test_rodrigues_matches_scipy():
    rng = np.random.default_rng(1)
    r = rng.normal(size=(50, 3)) * 2.0
    np.testing.assert_allclose(expmap_to_rotmat(r), Rotation.from_rotvec(r).as_matrix(), atol=1e-12)
    np.testing.assert_array_equal(expmap_to_rotmat(np.zeros((1, 3)))[0], np.eye(3))


def test_fk_hand_computed_case():
    """Rotate RightUpLeg (joint 1) by +90 deg about z: its child RightLeg (offset (0, -442.89, 0))
    moves, in the row-vector convention p = o R, to (-132.95, 0, 0) + (0, -442.89, 0) @ Rz(90)."""
    s = skeleton("h36m32")
    e = np.zeros((1, 32, 3))
    e[0, 1] = [0.0, 0.0, np.pi / 2]
    pos = forward_kinematics(e, s)[0]
    # (0, -a, 0) @ [[0, -1, 0], [1, 0, 0], [0, 0, 1]] = (-a, 0, 0)
    np.testing.assert_allclose(pos[1], [-132.948591, 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(pos[2], [-132.948591 - 442.894612, 0.0, 0.0], atol=1e-9)
    # the whole chain below follows the rotation; the other leg is untouched
    np.testing.assert_allclose(pos[3], [-132.948591 - 442.894612 - 454.206447, 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(pos[7], s.rest_positions_mm()[7], atol=1e-9)

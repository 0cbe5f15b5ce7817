"""The face part of a contact patch, in the probe frame."""

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw

from rsv_drake.robot.contact_analysis import ContactPatch, face_patch_in_probe_frame

X_WP = RigidTransform(RollPitchYaw(0.3, -0.2, 1.1), [0.6, -0.1, 0.25])


def test_face_triangles_are_kept_in_P_and_the_side_wall_dropped():
    p_P = np.array(
        [[0, 0, 0], [0.005, 0, 0], [0, 0.01, 0], [0.005, 0, -0.004], [0.005, 0.01, -0.004]]
    )
    p_W = (X_WP.rotation().matrix() @ p_P.T).T + X_WP.translation()
    tris = np.array([[0, 1, 2], [1, 3, 4]])  # the face, then a wall triangle
    patch = ContactPatch(p_W, np.arange(5.0), tris)
    face = face_patch_in_probe_frame(patch, X_WP)
    assert np.allclose(face.vertices_W, p_P, atol=1e-12)
    assert face.triangles.tolist() == [[0, 1, 2]]
    assert np.array_equal(face.pressures, np.arange(5.0))
    empty = face_patch_in_probe_frame(ContactPatch(p_W, np.arange(5.0), tris[1:]), X_WP)
    assert empty.num_triangles == 0

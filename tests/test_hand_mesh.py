import numpy as np
import pytest
import trimesh

from tracker.model.hand_mesh import build_hand_mesh, round_cone_sdf
from tracker.model.hand_model import HandModel

from .test_hand_model import random_theta


@pytest.fixture(scope="module")
def mesh():
    return build_hand_mesh(HandModel())


def test_mesh_is_watertight_and_hand_sized(mesh):
    tm = mesh.trimesh()
    assert tm.is_watertight and tm.is_winding_consistent
    assert tm.volume > 0
    ext = tm.extents
    assert 0.2 < ext.max() < 0.35  # forearm stub to middle fingertip
    assert 2e-4 < tm.volume < 8e-4  # m^3: a hand and a short stub of forearm


def test_lbs_with_one_bone_reproduces_rigid_binding(mesh, rng):
    m = mesh.model
    one_hot_w = np.zeros_like(mesh.weights)
    one_hot_w[:, 0] = 1.0
    one_hot_b = mesh.weight_bones.copy()
    one_hot_b[:, 0] = mesh.bone
    for _ in range(5):
        pose = m.forward(random_theta(m, rng))
        np.testing.assert_allclose(mesh.skinned(pose, one_hot_w, one_hot_b), mesh.rigid(pose), atol=1e-12)


def test_lbs_at_rest_is_the_rest_mesh(mesh):
    m = mesh.model
    th = np.zeros(28)
    th[0:3] = (0.1, 0.2, 0.7)
    pose = m.forward(th)
    np.testing.assert_allclose(mesh.skinned(pose), mesh.vertices_rest + th[0:3], atol=1e-12)
    np.testing.assert_allclose(mesh.rigid(pose), mesh.vertices_rest + th[0:3], atol=1e-12)
    np.testing.assert_allclose(mesh.weights.sum(axis=1), 1.0)


def test_vertices_lie_on_the_blended_surface(mesh):
    # every vertex is within a voxel of the nearest round cone's surface (smooth blending shrinks gaps)
    m = mesh.model
    rest = m.forward(np.zeros(28))
    d = np.full(len(mesh.vertices_rest), np.inf)
    for c in m.capsules():
        F = rest.root_frames[c.bone]
        a, b = F[:3, :3] @ c.p0 + F[:3, 3], F[:3, :3] @ c.p1 + F[:3, 3]
        d = np.minimum(d, round_cone_sdf(mesh.vertices_rest, a, b, c.r0, c.r1))
    assert np.all(d > -0.004) and np.all(d < 0.003)


def test_left_mesh_is_outward_and_exports(tmp_path):
    mesh = build_hand_mesh(HandModel(side="left"))
    tm = mesh.trimesh()
    assert tm.is_watertight and tm.volume > 0
    path = mesh.export(tmp_path / "left.obj")
    back = trimesh.load(path, force="mesh", process=False)
    assert len(back.faces) == len(mesh.faces)
    glb = mesh.export(tmp_path / "hand.glb")
    assert glb.stat().st_size > 1000


def test_round_cone_sdf_known_values():
    a, b = np.zeros(3), np.array([1.0, 0, 0])
    p = np.array([[0.5, 0.3, 0.0], [-0.5, 0, 0], [2.0, 0, 0], [0.5, 0, 0]])
    d = round_cone_sdf(p, a, b, 0.1, 0.1)
    np.testing.assert_allclose(d, [0.2, 0.4, 0.9, -0.1], atol=1e-12)

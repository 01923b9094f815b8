"""Contact normals as observations (issue #15): the wrench inversion of a sphere tip, the
geometric probes' noisy mesh normals, and the Observation's normal validation. No MuJoCo
needed."""

from dataclasses import replace

import numpy as np
import pytest
import trimesh

from gpatlas.actions import Observation, Slide
from gpatlas.sim.mujoco_probe import contact_from_wrench
from gpatlas.sim.probe import ProbeParams, SphereProbe, tilted_normals

NORMALS = ProbeParams(report_normals=True)


@pytest.fixture(scope="module")
def box():
    """A 10 x 10 x 5 cm box standing on z = 0 (top face at z = 0.05)."""
    mesh = trimesh.creation.box([0.1, 0.1, 0.05])
    mesh.apply_translation([0, 0, 0.025])
    return mesh


def _angle_deg(a, b):
    return float(np.degrees(np.arccos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b),
                                              -1, 1))))


def test_contact_from_wrench_inverts_a_point_contact():
    rng = np.random.default_rng(0)
    r = 0.02
    for _ in range(200):
        u = rng.normal(size=3)
        u /= np.linalg.norm(u)
        # a force pushing the sphere away from the contact, anywhere in a 60-degree cone
        f = -u + 1.7 * np.cross(u, rng.normal(size=3)) * rng.uniform()
        f *= rng.uniform(0.5, 20.0) / np.linalg.norm(f)
        if _angle_deg(f, -u) > 60:
            continue
        np.testing.assert_allclose(contact_from_wrench(f, np.cross(r * u, f), r), r * u,
                                   atol=1e-12)


def test_tilted_normals():
    rng = np.random.default_rng(1)
    n = rng.normal(size=(4000, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    assert tilted_normals(n, 0.0, rng) is n
    tilted = tilted_normals(n, 2.0, rng)
    np.testing.assert_allclose(np.linalg.norm(tilted, axis=1), 1.0)
    angles = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", n, tilted), -1, 1)))
    # two tangent axes of 2 degrees each: a Rayleigh angle of RMS 2 * sqrt(2) degrees
    assert np.sqrt(np.mean(angles ** 2)) == pytest.approx(2 * np.sqrt(2), rel=0.05)


def test_geometric_probes_report_noisy_mesh_normals(box):
    noisy = replace(NORMALS, normal_noise_deg=3.0)
    with pytest.raises(ValueError, match="normal_noise_deg > 0 needs rng"):
        SphereProbe(box, noisy)
    obs = SphereProbe(box, noisy, rng=np.random.default_rng(2)).execute(
        Slide([[-0.03, 0.0, 0.05], [0.03, 0.0, 0.05]], [[0, 0, -1], [0, 0, -1]]))
    tilts = [_angle_deg(v, [0, 0, 1]) for v in obs.contact_normals]
    assert 0.3 < np.mean(tilts) < 10.0


def test_observation_normals_are_unit_and_never_zero():
    obs = Observation(contacts=np.zeros((2, 3)), contact_normals=[[0, 0, 2.0], [0, 3.0, 4.0]])
    np.testing.assert_allclose(obs.contact_normals, [[0, 0, 1], [0, 0.6, 0.8]])
    assert Observation.from_dict(obs.to_dict()).to_dict() == obs.to_dict()
    with pytest.raises(ValueError, match="contact_normals must be finite, non-zero"):
        Observation(contacts=np.zeros((1, 3)), contact_normals=[[0, 0, 0]])
    with pytest.raises(ValueError, match=r"contact_normals \(1, 3\) must match contacts"):
        Observation(contacts=np.zeros((2, 3)), contact_normals=[[0, 0, 1]])

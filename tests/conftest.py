"""Test-session set-up shared by every test module."""

import numpy as np
import pytest
from threadpoolctl import threadpool_limits

# One BLAS thread, as the command line uses (see gpatlas.cli.main): the tests' matrices are
# small, and with two threads on a loaded 2-core machine OpenBLAS spends its time spinning.
threadpool_limits(limits=1, user_api="blas")


@pytest.fixture
def flying_mug_view(tmp_path):
    """A simulated camera view of the mug with flying pixels at half its depth edges, written
    in millimetres: (the cloud file, the camera's position in millimetres)."""
    from gpatlas.perception.io import write_cloud
    from gpatlas.sim.camera import CameraParams, DepthCamera
    from gpatlas.sim.objects import make_object

    camera = DepthCamera(CameraParams(flying_pixel_fraction=0.5))
    rng = np.random.default_rng(0)
    mesh = make_object("mug")
    eye, target = camera.default_viewpoint(mesh, rng)
    path = tmp_path / "view.xyz"
    write_cloud(path, camera.capture(mesh, rng, eye=eye, target=target) * 1000.0)
    return path, eye * 1000.0

"""What ``gpatlas objects`` prints about the built-in objects, without building them.

Building the eight meshes (``gpatlas.sim.objects``: manifold3d booleans, trimesh processing)
takes about two seconds of CPU; listing them should cost no more than starting the command.
The sizes are stored here; ``tests/sim/test_objects.py`` builds every object and checks them
(extents to 1 µm, exact face counts), so a change of a builder or of manifold3d that changes
a mesh fails the test until this table is updated.
"""

from __future__ import annotations

__all__ = ["CATALOGUE", "describe"]

#: name → (x, y, z extents in metres, number of faces) of each built-in object.
CATALOGUE: dict[str, tuple[float, float, float, int]] = {
    "bowl": (0.179904, 0.179904, 0.075000, 15360),
    "container": (0.171000, 0.106000, 0.086000, 17814),
    "funnel": (0.147000, 0.147000, 0.128000, 11328),
    "jug": (0.168775, 0.129723, 0.211937, 34922),
    "kettle": (0.207828, 0.159800, 0.171600, 19948),
    "ladle": (0.195976, 0.089952, 0.222205, 15402),
    "mug": (0.106929, 0.079957, 0.100000, 7476),
    "pot": (0.269957, 0.159914, 0.090000, 7044),
}


def describe(name: str) -> str:
    """One line of ``gpatlas objects``: name, extents in cm, faces."""
    x, y, z, faces = CATALOGUE[name]
    return f"{name:10s} {x * 100:5.1f} x {y * 100:5.1f} x {z * 100:5.1f} cm  {faces:6d} faces"

"""The simulated robotic campaign: a heritage interior, a robot with a laser scanner, a camera on the
scanner head, wheel encoders, an IMU and an optical tracking system, written as raw sensor files.

Modules, one job each:
- ``scene``: the interior as a triangle mesh with procedural reflectance and colour, ray casting.
- ``scanner``: spherical ray grid, range noise, reflectance, one E57 file per scan.
- ``camera``: the distorted pinhole camera, rendering photos, JPEG with EXIF, visibility truth.
- ``robot``: routes through doors, differential-drive motion, wheel/IMU logs, tracking-system logs.
- ``simulate``: the whole campaign from the site config's ``simulation`` block: raw/ and truth/.

Frames: site (world) frame z up; robot x forward, y left, z up; scanner as in CONTRACT.md; camera as
OpenCV (x right, y down, z forward). Poses T_a_b map b to a.

The scene protocol every module relies on::

    scene.cast(origins (N,3), directions (N,3) unit) -> Hits(t (N,) inf where no hit,
                                                           prim (N,) int, -1 where no hit,
                                                           normal (N,3))
    scene.surface(points (N,3), prim (N,)) -> (reflectance (N,) float in [0,1], rgb (N,3) uint8)
"""


from scanflow.params import params_from_dict  # noqa: E402  (the simulator's parameters use the shared helper)

__all__ = ["params_from_dict"]

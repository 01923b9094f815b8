"""A physical fingertip: a 2 cm sphere on a force/torque sensor, simulated with MuJoCo.

:class:`MujocoProbe` executes the same :class:`~gpatlas.actions.Poke` and
:class:`~gpatlas.actions.Slide` actions as the geometric probes of :mod:`gpatlas.sim.probe`
and answers with the same :class:`~gpatlas.actions.Observation`; the explorer cannot tell which
probe it has. It needs the optional ``physics`` extra (``pip install "gpatlas[physics]"``).

Collision representation (``docs/probes.md`` has the measured tolerance). MuJoCo replaces a mesh
geom by its convex hull in collisions, which would fill a bowl. The object is instead a *rigid
flex*: the mesh's own triangles, attached to one body, which MuJoCo collides as a non-convex
triangle soup. A 2-D flex element is a triangle thickened by a radius (the *skin*,
``_SKIN`` = 0.5 mm), so the tip's collision sphere is made smaller by the same amount: the
shrunk sphere touches the thickened triangle exactly when the full sphere touches the triangle
(Minkowski sums), and the contact geometry is the mesh's, with no decomposition error. Only
the triangles within reach of the action's tip path are put in the model built for that
action, which keeps a step cheap on large meshes: for a clamped object, a few millimetres
around each line up to the exact sphere sweep's first touch (the tip stops within a millimetre
of it); for a free one, ``MujocoProbeParams.crop_margin`` around the whole travel. When the
object is free, its contact with the table is its convex hull's (a rigid body resting on a plane
touches it only on its hull, so this is exact too); the hull collides with the table only, the
triangles with the tip only. The tip does not collide with the table (the in-hand scene's
obstruction model handles blocked approaches).

The fingertip is a sphere of ``ProbeParams.tip_radius`` on a carriage with three slide joints,
driven by stiff position servos (gravity compensated). The sensor is an ideal 6-axis
force/torque sensor at the sphere's centre: the sum of the contact wrenches on the tip, plus
optional Gaussian noise (``force_noise_std`` newtons on the force, that times the tip radius
on the torque).

Poke: the tip's leading point starts ``approach_distance`` before the target and the servo
target moves along the approach direction at ``speed`` for at most
``approach_distance + max_travel``. Contact is declared when the measured force exceeds
``contact_force``; the tip then stops. What is reported is what a real F/T sensor gives:

* the contact point from *intrinsic contact sensing*: with force F and torque τ about the
  centre of a sphere of radius r, the contact point c + r u solves r u × F = τ, |u| = 1 on the
  side the force pushes from — exact for one contact point whatever the friction;
* the contact normal = the force direction (outward), which tilts from the surface normal by
  the friction force, up to the friction cone's half-angle atan(friction): noisy like a real
  sensor;
* the contact force magnitude;
* free space and clearances as for the geometric probes (tip positions along the approach
  line, their travel to the stop).

Slide: the waypoint path is resampled as for the geometric probes. The first sample is a poke;
the tip then moves tangentially (at ``slide_speed``) to each next sample while a force servo
presses it along the sample's direction with ``slide_force``; at each sample the sensor is read
and a contact recorded when the force exceeds ``contact_force``. A sample reached without
contact within ``slide_press_limit`` beyond it (the surface fell away) is retried as a poke
from its approach start (the robot lifts and re-approaches); if that finds nothing either,
the sample is skipped and counted in the message.

Object: ``mode="clamped"`` (fixed in the world) or ``mode="free"`` (resting on a table at the
mesh's lowest point under gravity, with ``friction``, mass ``object_mass``). When free, touches
move it: contacts are where they were felt in the world frame, and :attr:`MujocoProbe.poses_`
records the object's pose after every action (the simulator's ground truth: not in the
observation), with :meth:`MujocoProbe.displacement` the largest distance a mesh vertex moved.

The simulation is deterministic: the same actions and noise generator give the same result.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import trimesh

from gpatlas._params import NON_NEGATIVE, POSITIVE, Options, Params, Real, Rule, param
from gpatlas.actions import Observation, Poke, Slide
from gpatlas.sim.probe import (
    ProbeParams,
    SphereProbe,
    _free_space,
    _slide_samples,
    _touch_message,
)
from gpatlas.sim.raycast import RayCaster

__all__ = ["FreeObjectMujocoProbe", "MujocoProbe", "MujocoProbeParams", "contact_from_wrench"]

#: Radius of the flex triangles (metres); the tip's collision sphere is smaller by as much.
_SKIN = 5e-4
#: Contype/conaffinity bits: the tip and the object's triangles; the object's hull and table.
_TIP_BITS, _TABLE_BITS = 1, 2
#: Crop margin of a clamped object's triangles around the tip's path (m).
_CLAMPED_MARGIN = 3e-3
#: Steps the slide's tangential reference waits at a sample before the sensor is read.
_DWELL_STEPS = 10


@dataclass(frozen=True)
class MujocoProbeParams(Params):
    """Physics of :class:`MujocoProbe` (SI units: metres, seconds, newtons, kilograms).

    The geometry of an action (approach distance, travel, free-space spacing, tip radius,
    slide resampling, contact noise, ``report_normals``) is the shared
    :class:`~gpatlas.sim.probe.ProbeParams`.

    Parameters
    ----------
    mode : {"clamped", "free"}
        The object fixed in the world, or resting free on a table under gravity.
    speed : float
        Approach speed of a poke (m/s).
    slide_speed : float
        Tangential speed while sliding (m/s).
    contact_force : float
        Force above which contact is declared (N); the real system used 1 N.
    slide_force : float
        Normal force held while sliding (N); at least ``contact_force``.
    slide_press_limit : float
        How far beyond a slide sample (along its direction) the pressing tip may go (m);
        with no contact by then the surface fell away, and the tip lifts and re-approaches.
        Without the limit a tip that meets a mug's inner wall from inside the cavity pressed
        on across it to the opposite wall when the path turned (issue #15).
    friction : float
        Coulomb friction coefficient of tip-object and object-table contacts.
    force_noise_std : float
        Standard deviation of Gaussian noise on each force component (N); the torque gets
        that times the tip radius (N m). Needs a noise generator when > 0.
    object_mass : float
        Mass of a free object (kg); its inertia is the mesh's at uniform density.
    tip_mass : float
        Mass of the fingertip (kg).
    servo_stiffness : float
        Stiffness of the tip's position servos (N/m).
    timestep : float
        Simulation time step (s).
    crop_margin : float
        For a free object: triangles farther than tip radius + this from the action's tip
        path are left out of the simulated model (m), so an object moved farther than this
        within one action could pass through the tip. A clamped object's crop is tight (3 mm
        plus half the largest gap between slide samples): the tip never leaves its path by
        more.
    settle_time : float
        Simulated time a free object is left to settle after each action, tip retracted (s).
    """

    mode: str = param("clamped", Options("clamped", "free"))
    speed: float = param(0.05, POSITIVE)
    slide_speed: float = param(0.02, POSITIVE)
    contact_force: float = param(1.0, POSITIVE)
    slide_force: float = param(2.0, POSITIVE)
    slide_press_limit: float = param(0.02, POSITIVE)
    friction: float = param(0.5, NON_NEGATIVE)
    force_noise_std: float = param(0.0, NON_NEGATIVE)
    object_mass: float = param(0.3, POSITIVE)
    tip_mass: float = param(0.05, POSITIVE)
    servo_stiffness: float = param(2000.0, POSITIVE)
    timestep: float = param(0.002, Real(0, 0.01, closed="right"))
    crop_margin: float = param(0.02, POSITIVE)
    settle_time: float = param(0.3, NON_NEGATIVE)

    _relations = (Rule(lambda p: p.slide_force >= p.contact_force,
                       "slide_force ({slide_force}) must be >= contact_force ({contact_force})"),)

    @property
    def servo_damping(self) -> float:
        """Critical damping of the servo for the tip's mass (N s/m)."""
        return 2.0 * float(np.sqrt(self.servo_stiffness * self.tip_mass))


def contact_from_wrench(force, torque, radius):
    """The contact point on a sphere from the force and torque felt at its centre.

    Intrinsic contact sensing: a single contact at ``r u`` from the centre exerting ``force``
    on the sphere gives ``torque = r u × force``; with ``|u| = 1`` and the contact on the side
    the force pushes from (``u . force < 0``) this has one solution.

    Parameters
    ----------
    force : (3,) float
        Force on the tip (N), non-zero.
    torque : (3,) float
        Torque on the tip about its centre (N m).
    radius : float
        Tip radius (m).

    Returns
    -------
    offset : (3,) float
        Contact point minus the sphere's centre (metres, length ``radius``).
    """
    f = np.asarray(force, dtype=float)
    ff = float(f @ f)
    a0 = np.cross(f, np.asarray(torque, dtype=float) / radius) / ff
    # the torque's component along f is noise (a point force has none): a0 is already
    # perpendicular to f; clip |a0| <= 1 for the same reason
    along = np.sqrt(max(0.0, 1.0 - float(a0 @ a0)))
    u = a0 - along * f / np.sqrt(ff)
    return radius * u / np.linalg.norm(u)


def _segment_distances(points, a, b):
    """Distance from each point (n, 3) to the nearest of the segments a[j]-b[j] (m, 3)."""
    best = np.full(points.shape[0], np.inf)
    for p0, p1 in zip(a, b, strict=True):
        e = p1 - p0
        ee = float(e @ e)
        t = np.clip((points - p0) @ e / ee, 0.0, 1.0) if ee > 0 else np.zeros(points.shape[0])
        best = np.minimum(best, np.linalg.norm(points - p0 - t[:, None] * e, axis=1))
    return best


def _quat_to_matrix(q):
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def _fmt(values) -> str:
    return " ".join(f"{v:.17g}" for v in np.asarray(values, dtype=float).ravel())


class MujocoProbe:
    """A sphere-tipped fingertip on a force/torque sensor, simulated with MuJoCo.

    Parameters
    ----------
    mesh : trimesh.Trimesh or RayCaster
        The true object (metres; any mesh, concave ones included). Its frame is the world
        frame at the start; a free object rests on a table at its lowest point.
    params : ProbeParams, optional
        The action geometry shared with the geometric probes.
    rng : numpy.random.Generator, optional
        Required when ``params.contact_noise_std > 0`` or ``physics.force_noise_std > 0``.
    physics : MujocoProbeParams, optional

    Attributes
    ----------
    poses_ : list of dict
        After each action: ``{"position": (3,), "quaternion": (4,) wxyz}``, the object's pose
        relative to its settled start pose (free mode; clamped objects never move).
    sim_time_ : float
        Simulated seconds so far (for speed measurements).
    """

    name = "mujoco"

    def __init__(self, mesh, params: ProbeParams | None = None,
                 rng: np.random.Generator | None = None,
                 physics: MujocoProbeParams | None = None):
        if isinstance(mesh, RayCaster):
            mesh = mesh.mesh
        if not isinstance(mesh, trimesh.Trimesh):
            raise ValueError(
                f"a probe needs a trimesh.Trimesh or RayCaster, got {type(mesh).__name__}")
        if len(mesh.faces) == 0:
            raise ValueError("MujocoProbe needs a mesh with at least one face")
        self.params = ProbeParams() if params is None else params
        if not isinstance(self.params, ProbeParams):
            raise ValueError(f"params must be a ProbeParams, got {type(params).__name__}")
        self.physics = MujocoProbeParams() if physics is None else physics
        if not isinstance(self.physics, MujocoProbeParams):
            raise ValueError(f"physics must be a MujocoProbeParams, got {type(physics).__name__}")
        if self.params.tip_radius <= 2 * _SKIN:
            raise ValueError(f"MujocoProbe needs ProbeParams.tip_radius > {2 * _SKIN} m, got "
                             f"{self.params.tip_radius!r}")
        self.mesh = mesh
        self.rng = rng
        try:
            import mujoco
        except ImportError as err:  # pragma: no cover - the extra is installed in tests
            raise ImportError('the mujoco probe needs the physics extra: '
                              'pip install "gpatlas[physics]"') from err
        self._mj = mujoco
        self._vertices = np.asarray(mesh.vertices, dtype=float)
        self._faces = np.asarray(mesh.faces, dtype=np.int64)
        tri = self._vertices[self._faces]
        self._centroids = tri.mean(axis=1)
        self._bound = np.linalg.norm(tri - self._centroids[:, None], axis=2).max(axis=1)
        self._pos = np.zeros(3)
        self._quat = np.array([1.0, 0.0, 0.0, 0.0])
        self._far = self._vertices.max(axis=0) + 1.0  # where the lifted tip waits
        self.poses_: list[dict] = []
        self.sim_time_ = 0.0
        if self.physics.mode == "free":
            self._settle_start()

    # --- the model ---------------------------------------------------------------------

    def _inertial(self) -> str:
        body = self.mesh if self.mesh.is_volume else self.mesh.convex_hull
        props = body.mass_properties
        scale = self.physics.object_mass / props["mass"] if props["mass"] > 0 else 0.0
        inertia = props["inertia"] * scale
        full = [inertia[0, 0], inertia[1, 1], inertia[2, 2],
                inertia[0, 1], inertia[0, 2], inertia[1, 2]]
        return (f'<inertial pos="{_fmt(props["center_mass"])}" '
                f'mass="{self.physics.object_mass!r}" fullinertia="{_fmt(full)}"/>')

    def _xml(self, faces) -> str:
        p, ph = self.params, self.physics
        free = ph.mode == "free"
        used, local = np.unique(self._faces[faces], return_inverse=True)
        flex = ""
        if used.size:
            flex = (f'<deformable><flex name="object" dim="2" body="object" radius="{_SKIN}" '
                    f'vertex="{_fmt(self._vertices[used])}" '
                    f'element="{" ".join(map(str, local.ravel()))}">'
                    f'<contact selfcollide="none" condim="3" friction="{ph.friction!r}" '
                    f'solref="{2 * ph.timestep!r} 1" '
                    f'contype="{_TIP_BITS}" conaffinity="{_TIP_BITS}"/></flex></deformable>')
        asset, hull, table, joint = "", "", "", ""
        if free:
            h = self.mesh.convex_hull
            asset = (f'<asset><mesh name="hull" vertex="{_fmt(h.vertices)}" '
                     f'face="{" ".join(map(str, h.faces.ravel()))}"/></asset>')
            hull = (f'<geom type="mesh" mesh="hull" contype="{_TABLE_BITS}" '
                    f'conaffinity="{_TABLE_BITS}" friction="{ph.friction!r}" group="3"/>')
            table = (f'<geom name="table" type="plane" size="0 0 1" '
                     f'pos="0 0 {self._vertices[:, 2].min():.17g}" contype="{_TABLE_BITS}" '
                     f'conaffinity="{_TABLE_BITS}" friction="{ph.friction!r}"/>')
            joint = '<freejoint name="object"/>'
        kp, kv = ph.servo_stiffness, ph.servo_damping
        servos = "".join(f'<position joint="{a}" kp="{kp!r}" kv="{kv!r}"/>' for a in "xyz")
        return f"""<mujoco model="gpatlas-fingertip">
<compiler angle="radian"/>
<option timestep="{ph.timestep!r}" gravity="0 0 -9.81" integrator="implicitfast" cone="elliptic"/>
{asset}
<worldbody>
{table}
<body name="object" pos="{_fmt(self._pos)}" quat="{_fmt(self._quat)}">
{joint}{self._inertial() if free else ""}{hull}
</body>
<body name="tip" gravcomp="1">
<joint name="x" type="slide" axis="1 0 0"/><joint name="y" type="slide" axis="0 1 0"/>
<joint name="z" type="slide" axis="0 0 1"/>
<geom name="tip" type="sphere" size="{p.tip_radius - _SKIN!r}" mass="{ph.tip_mass!r}"
 friction="{ph.friction!r}" contype="{_TIP_BITS}" conaffinity="{_TIP_BITS}"/>
</body>
</worldbody>
{flex}
<actuator>{servos}</actuator>
</mujoco>"""

    def _reach(self, tips, dirs):
        """How far along each line the tip can go: the whole travel for a free object; for a
        clamped one, to the exact sphere sweep's first touch plus the crop margin (the tip
        stops within a millimetre of it), so the model holds only the triangles near it."""
        travel = np.full(tips.shape[0], self.params.travel)
        if self.physics.mode == "free":
            return travel
        if not hasattr(self, "_sweeper"):
            self._sweeper = SphereProbe(self.mesh, replace(
                self.params, contact_noise_std=0.0, normal_noise_deg=0.0))
        return np.minimum(travel, self._sweeper._sweep(tips, dirs)["stop"] + _CLAMPED_MARGIN)

    def _build(self, centre_starts, centre_ends):
        """Compile the model with the triangles within reach of the tip's segments."""
        rot = _quat_to_matrix(self._quat)
        to_local = lambda x: (x - self._pos) @ rot  # noqa: E731 - world -> object frame
        if self.physics.mode == "free":
            margin = self.physics.crop_margin
        else:  # the tip strays from its lines only between slide samples
            gaps = np.linalg.norm(np.diff(centre_starts, axis=0), axis=1)
            margin = _CLAMPED_MARGIN + 0.5 * (gaps.max() if gaps.size else 0.0)
        reach = self.params.tip_radius + margin
        dist = _segment_distances(self._centroids, to_local(centre_starts),
                                  to_local(centre_ends))
        faces = np.flatnonzero(dist <= reach + self._bound)
        model = self._mj.MjModel.from_xml_string(self._xml(faces))
        data = self._mj.MjData(model)
        self._model, self._data = model, data
        self._tip_geom = self._mj.mj_name2id(model, self._mj.mjtObj.mjOBJ_GEOM, "tip")
        self._tip_dofs = np.array([model.jnt_dofadr[self._mj.mj_name2id(
            model, self._mj.mjtObj.mjOBJ_JOINT, a)] for a in "xyz"])
        first = model.jnt_qposadr[self._mj.mj_name2id(model, self._mj.mjtObj.mjOBJ_JOINT, "x")]
        self._tip_qpos = slice(first, first + 3)  # the three slide joints, in order
        return faces.size

    def _settle_start(self):
        """Let the free object settle on the table once: its reference pose."""
        self._build(self._far[None], self._far[None])
        self._place_tip(self._far)
        self._settle()
        self._pos0, self._quat0 = self._pos.copy(), self._quat.copy()

    # --- stepping and sensing ------------------------------------------------------------

    def _place_tip(self, centre):
        d = self._data
        d.qpos[self._tip_qpos] = centre
        d.qvel[self._tip_dofs] = 0.0
        d.ctrl[:] = centre
        self._mj.mj_forward(self._model, d)

    def _step(self, command):
        self._data.ctrl[:] = command
        self._mj.mj_step(self._model, self._data)
        self.sim_time_ += self._model.opt.timestep

    def _centre(self):
        return self._data.qpos[self._tip_qpos].copy()

    def _wrench(self):
        """(force (3,), torque about the tip's centre (3,)) of the contacts on the tip."""
        d, m = self._data, self._model
        force, torque = np.zeros(3), np.zeros(3)
        if d.ncon == 0:
            return force, torque
        centre = self._centre()
        f6 = np.zeros(6)
        for i in range(d.ncon):
            c = d.contact[i]
            if self._tip_geom not in (c.geom[0], c.geom[1]):
                continue
            self._mj.mj_contactForce(m, d, i, f6)
            f = c.frame.reshape(3, 3).T @ f6[:3]  # force on the second geom, world frame
            if c.geom[0] == self._tip_geom:
                f = -f
            force += f
            torque += np.cross(c.pos - centre, f)
        return force, torque

    def _sense(self):
        """The sensor's reading: the contact wrench plus its noise."""
        force, torque = self._wrench()
        std = self.physics.force_noise_std
        if std > 0:
            force = force + self.rng.normal(0.0, std, 3)
            torque = torque + self.rng.normal(0.0, std * self.params.tip_radius, 3)
        return force, torque

    def _overlapping(self) -> bool:
        d = self._data
        return any(self._tip_geom in (d.contact[i].geom[0], d.contact[i].geom[1])
                   and d.contact[i].dist < 0 for i in range(d.ncon))

    def _felt(self, force, torque):
        """(contact point, outward normal, |force|) from a reading above the threshold."""
        magnitude = float(np.linalg.norm(force))
        point = self._centre() + contact_from_wrench(force, torque, self.params.tip_radius)
        return point, force / magnitude, magnitude

    def _settle(self):
        steps = round(self.physics.settle_time / self._model.opt.timestep)
        command = self._data.ctrl.copy()
        for _ in range(steps):
            self._step(command)
        self._read_pose()

    def _read_pose(self):
        if self.physics.mode == "free":
            q = self._data.qpos[:7]
            self._pos, self._quat = q[:3].copy(), q[3:7] / np.linalg.norm(q[3:7])

    # --- actions -------------------------------------------------------------------------

    def _approach(self, c0, direction, travel):
        """Drive the tip from centre ``c0`` along ``direction`` until the force threshold.

        Returns ``(stop, felt)``: the centre's travel along the line and (point, normal,
        force) or None without contact; ``stop = 0`` with ``felt = "inside"`` when the tip
        started inside the object.
        """
        ph = self.physics
        self._place_tip(c0)
        if self._overlapping():
            return 0.0, "inside"
        step = ph.speed * self._model.opt.timestep
        n = int(np.ceil(travel / step))
        for k in range(1, n + 1):
            self._step(c0 + min(travel, k * step) * direction)
            force, torque = self._sense()
            if force @ force > ph.contact_force ** 2:
                return float((self._centre() - c0) @ direction), self._felt(force, torque)
        return travel, None

    def _press_to(self, goal, direction, limit):
        """Slide tangentially to centre ``goal`` pressing along ``direction``; read there."""
        ph = self.physics
        dt = self._model.opt.timestep
        offset = ph.slide_force / ph.servo_stiffness
        y = self._centre()
        tangential = goal - y - ((goal - y) @ direction) * direction
        # the tangential reference moves at slide_speed (then dwells a little, for the lag);
        # the normal one stays ``offset`` ahead of the tip: the servo presses with slide_force
        n = int(np.ceil(np.linalg.norm(tangential) / (ph.slide_speed * dt)))
        for k in range(1, n + _DWELL_STEPS + 1):
            target = y + min(1.0, k / max(n, 1)) * tangential
            along = min(self._centre() @ direction + offset, limit)
            self._step(target - (target @ direction) * direction + along * direction)
        force, torque = self._sense()
        if force @ force > ph.contact_force ** 2:
            return self._felt(force, torque)
        return None

    def _inside_contact(self, centre):
        """Closest mesh point and normal when the tip started inside (as SphereProbe does)."""
        rot = _quat_to_matrix(self._quat)
        local = (centre - self._pos) @ rot
        closest, _, _ = trimesh.proximity.closest_point(self.mesh, local[None])
        point = closest[0] @ rot.T + self._pos
        gap = centre - point
        norm = np.linalg.norm(gap)
        return point, gap / norm if norm > 0 else np.array([0.0, 0.0, 1.0]), 0.0

    def execute(self, action: Poke | Slide) -> Observation:
        """Execute a :class:`Poke` or :class:`Slide` and return what was felt."""
        if isinstance(action, Poke):
            points, dirs = action.target[None], action.direction[None]
        elif isinstance(action, Slide):
            points, dirs = _slide_samples(action.waypoints, action.directions, self.params)
        else:
            raise ValueError(f"{type(self).__name__} cannot execute {type(action).__name__}; "
                             "expected Poke or Slide")
        p = self.params
        if (p.contact_noise_std > 0 or self.physics.force_noise_std > 0) and not isinstance(
                self.rng, np.random.Generator):
            raise ValueError("contact or force noise needs rng=numpy.random.Generator, "
                             f"got {self.rng!r}")
        tips = points - p.approach_distance * dirs        # leading point's start
        c0 = tips - p.tip_radius * dirs                    # centre's start
        if self._build(c0, c0 + self._reach(tips, dirs)[:, None] * dirs) == 0:  # none near
            obs = self._observation(tips, dirs, [(p.travel, None)] * len(points), inside=[])
            self.poses_.append(self._pose())
            return obs
        results, inside = [], []
        for k in range(len(points)):
            felt = None
            if k > 0 and results[-1][1] is not None and inside[-1:] != [k - 1]:
                # in contact: press along to the next sample
                press = min(p.max_travel, self.physics.slide_press_limit)
                limit = (points[k] + (press - p.tip_radius) * dirs[k]) @ dirs[k]
                felt = self._press_to(points[k] - p.tip_radius * dirs[k], dirs[k], limit)
            stop = p.travel
            if felt is None:  # the first sample, or the surface was lost: lift, re-approach
                stop, felt = self._approach(c0[k], dirs[k], p.travel)
            if isinstance(felt, str):
                inside.append(k)
                felt = self._inside_contact(c0[k])
            results.append((stop, felt))
        self._retract()
        self.poses_.append(self._pose())
        return self._observation(tips, dirs, results, inside)

    def _retract(self):
        """Lift the tip away (far above the object) and let a free object settle."""
        if self.physics.mode == "free":
            self._place_tip(self._far)
            self._settle()

    def _pose(self) -> dict:
        """The object's pose relative to its settled start (world frame displacement of its
        origin, and the rotation since the start as a quaternion w, x, y, z)."""
        if self.physics.mode != "free":
            return {"position": np.zeros(3), "quaternion": np.array([1.0, 0.0, 0.0, 0.0])}
        rel = _quat_to_matrix(self._quat) @ _quat_to_matrix(self._quat0).T
        return {"position": self._pos - self._pos0, "quaternion": _matrix_to_quat(rel)}

    def displacement(self) -> float:
        """Largest distance (metres) any mesh vertex has moved from the settled start pose."""
        if self.physics.mode != "free":
            return 0.0
        start = self._vertices @ _quat_to_matrix(self._quat0).T + self._pos0
        now = self._vertices @ _quat_to_matrix(self._quat).T + self._pos
        return float(np.max(np.linalg.norm(now - start, axis=1)))

    def _observation(self, tips, dirs, results, inside) -> Observation:
        p = self.params
        hit = [felt is not None for _, felt in results]
        contacts = np.array([felt[0] for _, felt in results if felt is not None]).reshape(-1, 3)
        normals = np.array([felt[1] for _, felt in results if felt is not None]).reshape(-1, 3)
        forces = np.array([felt[2] for _, felt in results if felt is not None])
        if p.contact_noise_std > 0 and contacts.shape[0]:
            contacts = contacts + self.rng.normal(0.0, p.contact_noise_std, contacts.shape)
        stop0, felt0 = results[0]
        if 0 in inside:
            free, clearance = np.zeros((0, 3)), np.zeros(0)
        else:
            free, clearance = _free_space(tips[0], dirs[0], stop0, p.free_space_spacing,
                                          exclude_last=felt0 is not None)
        return Observation(contacts=contacts, free_space=free, free_space_clearance=clearance,
                           contact_normals=normals if p.report_normals else None,
                           contact_forces=forces, status="contact" if any(hit) else "no_contact",
                           message=_touch_message(len(inside), hit.count(False), len(hit),
                                                  slide=len(results) > 1))


class FreeObjectMujocoProbe(MujocoProbe):
    """:class:`MujocoProbe` with the object free on a table (``--probe mujoco-free``): the
    same, with ``physics`` defaulting to ``MujocoProbeParams(mode="free")``."""

    name = "mujoco-free"

    def __init__(self, mesh, params: ProbeParams | None = None,
                 rng: np.random.Generator | None = None,
                 physics: MujocoProbeParams | None = None):
        super().__init__(mesh, params, rng,
                         MujocoProbeParams(mode="free") if physics is None else physics)


def _matrix_to_quat(r):
    """Unit quaternion (w, x, y, z) of a rotation matrix."""
    w = np.sqrt(max(0.0, 1.0 + r[0, 0] + r[1, 1] + r[2, 2])) / 2
    x = np.copysign(np.sqrt(max(0.0, 1.0 + r[0, 0] - r[1, 1] - r[2, 2])) / 2, r[2, 1] - r[1, 2])
    y = np.copysign(np.sqrt(max(0.0, 1.0 - r[0, 0] + r[1, 1] - r[2, 2])) / 2, r[0, 2] - r[2, 0])
    z = np.copysign(np.sqrt(max(0.0, 1.0 - r[0, 0] - r[1, 1] + r[2, 2])) / 2, r[1, 0] - r[0, 1])
    q = np.array([w, x, y, z])
    return q / np.linalg.norm(q)

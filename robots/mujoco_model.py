"""The robot as a MuJoCo model: the same URDF, the robot's geometry, obstacle spheres.

:func:`build_mujoco_model` compiles the robot's URDF with MuJoCo's own URDF importer
(``mujoco.MjSpec.from_string``; nothing is downloaded) and then edits the spec. The robot's
geometry (the geoms mink checks against the obstacles) is one of :data:`GEOMETRIES`:

- ``"regions"`` (veer's own safety geometry): the URDF's collision geoms are dropped; in
  their place every safety region becomes one geom on the body that carries it: a capsule
  with the region's axis endpoints and radius, or a sphere when both endpoints coincide;
- ``"links"`` (a scene as mink's arm examples build one): every collision cylinder of a
  moving link of the URDF becomes a capsule of the same radius, axis and half-length
  (collision spheres stay spheres; geoms of the fixed base are dropped), and every body of
  the tool (``ToolSpec.bodies``, cylinders and spheres in the flange frame) is added the same
  way on the flange's link. The iiwa 14 gets one capsule per link (7).

And in both:

- a site ``tool`` sits at the tool point with the tool frame's orientation;
- ``n_obstacles`` mocap bodies each carry one sphere geom. Their centres are written to
  ``data.mocap_pos`` and their radii to ``model.geom_size`` every tick
  (:class:`ObstacleSlots`, or :meth:`MujocoRobot.set_obstacles`);
- joint ranges are the robot's position limits (``RobotModel.q_min_rad`` / ``q_max_rad``).

Collision filtering: robot geoms have ``contype = 1, conaffinity = 2`` and obstacle geoms
``contype = 2, conaffinity = 1``, so a robot geom collides with an obstacle geom and
nothing else (no self-collision, no obstacle-obstacle pair; there is no floor).

Conventions match pinocchio's: the MuJoCo world is the robot's base frame (the URDF
root is re-expressed in it when they differ), joints are in ``RobotModel.joint_names``
order, and a body's frame is its URDF link frame, which is the frame of the joint
that moves it in pinocchio. Kinematics only: masses and gravity are irrelevant.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from robots.errors import InputError, RobotConfigError, join_names
from robots.model import RobotModel

__all__ = [
    "GEOMETRIES",
    "OBSTACLE_PARK_M",
    "TOOL_SITE",
    "MujocoRobot",
    "ObstacleSlots",
    "build_mujoco_model",
]

GEOMETRIES: tuple[str, ...] = ("regions", "links")
"""Robot geometries of the MuJoCo model: veer's safety regions, or the URDF's link cylinders."""

TOOL_SITE = "tool"
"""Name of the MuJoCo site at the tool point."""

OBSTACLE_PARK_M = 100.0
"""Distance from the base at which unused obstacle spheres are parked, m."""

_ROBOT_BIT = 1
_OBSTACLE_BIT = 2
_SPHERE_TOL_M = 1e-12
_INITIAL_RADIUS_M = 0.01  # MuJoCo compiles only positive sizes; set_obstacles overwrites it


class ObstacleSlots:
    """Writes obstacle spheres into one ``MjData`` (and its model) with no per-tick waste.

    Holds views of ``data.mocap_pos`` and ``model.geom_size`` (a MuJoCo array attribute
    builds a new numpy view at every access), writes only the rows in use and parks the
    other slots only when the number in use changes. It must then be the only writer of the
    obstacle slots of that ``data`` (and of the model's obstacle radii).

    Args:
        mj: The model the slots belong to.
        data: Data of ``mj.model`` (e.g. ``mink.Configuration.data``).
    """

    def __init__(self, mj: MujocoRobot, data: mujoco.MjData) -> None:
        self.n_slots = mj.n_obstacles
        self._pos = data.mocap_pos[_as_slice(mj.obstacle_mocap_ids)]
        self._size = mj.model.geom_size[_as_slice(mj.obstacle_geom_ids), 0]
        if self.n_slots and not (
            np.shares_memory(self._pos, data.mocap_pos)
            and np.shares_memory(self._size, mj.model.geom_size)
        ):
            # build_mujoco_model adds the obstacles last, so their ids are consecutive.
            raise InputError("mj: obstacle mocap rows and geoms must have consecutive ids")
        self._pos[:] = (OBSTACLE_PARK_M, 0.0, 0.0)
        self._placed = 0

    def write(self, position_m: np.ndarray, radius_m: np.ndarray) -> None:
        """Place the first ``len(position_m)`` obstacle spheres; park the others far away.

        Run the kinematics (``mj_kinematics``) afterwards before reading geom poses. Parked
        spheres keep their last radius and sit :data:`OBSTACLE_PARK_M` from the base.

        Args:
            position_m: (P, 3) sphere centres, world (base) frame, m; P <= M.
            radius_m: (P,) sphere radii, m, >= 0.

        Raises:
            InputError: More obstacles than slots, or mismatched shapes.
        """
        n = len(position_m)
        if n > self.n_slots:
            raise InputError(
                f"position_m: {n} obstacles but the model has {self.n_slots} slots; "
                "build the model with more (build_mujoco_model(robot, n_obstacles=...))"
            )
        if np.shape(position_m) != (n, 3) or np.shape(radius_m) != (n,):
            raise InputError(
                f"position_m must be (P, 3) and radius_m (P,), got {np.shape(position_m)} "
                f"and {np.shape(radius_m)}"
            )
        if n:
            self._pos[:n] = position_m
            self._size[:n] = radius_m
        if n < self._placed:
            self._pos[n : self._placed] = (OBSTACLE_PARK_M, 0.0, 0.0)
        self._placed = n


@dataclass(frozen=True)
class MujocoRobot:
    """A compiled MuJoCo model of one robot with its geometry and obstacle slots.

    Attributes:
        model: The compiled model. Obstacle radii live in ``model.geom_size`` and are
            changed by :meth:`set_obstacles` / :class:`ObstacleSlots`; treat everything
            else as read-only.
        joint_names: (n,) joint names, same order as ``RobotModel.joint_names``
            (``qpos`` index i is joint i).
        tool_site: Name of the site at the tool point.
        geometry: The robot geometry, one of :data:`GEOMETRIES`.
        robot_geom_names: (G,) geom names of the robot's geometry: the regions (in region
            order) or the link capsules (in body order, then the tool's bodies).
        robot_geom_ids: (G,) their geom ids.
        obstacle_geom_names: (M,) geom name of every obstacle slot.
        obstacle_geom_ids: (M,) geom ids of the obstacle spheres.
        obstacle_mocap_ids: (M,) mocap index of every obstacle body (row of ``data.mocap_pos``).
    """

    model: mujoco.MjModel
    joint_names: tuple[str, ...]
    tool_site: str
    geometry: str
    robot_geom_names: tuple[str, ...]
    robot_geom_ids: np.ndarray
    obstacle_geom_names: tuple[str, ...]
    obstacle_geom_ids: np.ndarray
    obstacle_mocap_ids: np.ndarray

    @property
    def n_obstacles(self) -> int:
        """Number of obstacle slots M."""
        return len(self.obstacle_geom_ids)

    @property
    def region_geom_names(self) -> tuple[str, ...]:
        """(K,) geom name of every safety region, in region order (``geometry="regions"``)."""
        return self.robot_geom_names if self.geometry == "regions" else ()

    @property
    def region_geom_ids(self) -> np.ndarray:
        """(K,) geom ids of the safety regions (empty unless ``geometry="regions"``)."""
        return self.robot_geom_ids if self.geometry == "regions" else self.robot_geom_ids[:0]

    def set_obstacles(
        self, data: mujoco.MjData, position_m: np.ndarray, radius_m: np.ndarray
    ) -> None:
        """Place the first ``len(position_m)`` obstacle spheres; park the others far away.

        Writes every slot of ``data.mocap_pos`` (a one-off call; a control loop keeps an
        :class:`ObstacleSlots`, which writes only what changed) and ``model.geom_size``:
        run the kinematics (``mj_kinematics``) afterwards before reading geom poses.

        Args:
            data: Data of :attr:`model` (e.g. ``mink.Configuration.data``).
            position_m: (P, 3) sphere centres, world (base) frame, m; P <= M.
            radius_m: (P,) sphere radii, m, >= 0.

        Raises:
            InputError: More obstacles than slots, or mismatched shapes.
        """
        ObstacleSlots(self, data).write(position_m, radius_m)


def build_mujoco_model(
    robot: RobotModel, n_obstacles: int, geometry: str = "regions"
) -> MujocoRobot:
    """Compile the MuJoCo model of ``robot`` with ``n_obstacles`` mocap obstacle spheres.

    Region geometry, the tool site and the tool's bodies are read from ``robot``'s last
    kinematic update (the robot itself is not modified): each endpoint is expressed in the
    frame of the joint that moves it, which is exact whatever the configuration.

    Args:
        robot: The robot, loaded from a URDF (``robot.urdf_path`` must be set).
        n_obstacles: Number of obstacle slots M (>= 0).
        geometry: The robot's geometry, one of :data:`GEOMETRIES` (module docstring).

    Returns:
        The compiled model and the names and ids of its geoms, tool site and obstacles.

    Raises:
        RobotConfigError: No URDF, the URDF's joints differ from the robot's, or (links) a
            moving link has a collision geom that is not a cylinder or a sphere.
        InputError: ``n_obstacles`` is negative or ``geometry`` unknown.
    """
    if n_obstacles < 0:
        raise InputError(f"n_obstacles must be >= 0, got {n_obstacles}")
    if geometry not in GEOMETRIES:
        raise InputError(f"geometry must be one of {join_names(GEOMETRIES)}, got {geometry!r}")
    if robot.urdf_path is None:
        raise RobotConfigError(
            f"robot {robot.name!r} has no URDF file; the MuJoCo model is compiled from it",
            field="urdf",
        )
    spec = mujoco.MjSpec.from_string(robot.urdf_path.read_text(encoding="utf-8"))
    if geometry == "regions":
        for geom in list(spec.geoms):
            spec.delete(geom)
    _reroot(spec, robot)
    bodies = _bodies_by_joint(spec, robot)
    if geometry == "regions":
        robot_names = _add_regions(robot, bodies)
    else:
        robot_names = _link_capsules(spec, robot, bodies)

    pin_model = robot.model
    tool = pin_model.frames[pin_model.getFrameId(robot.tool_frame)]
    site = bodies[tool.parentJoint].add_site(name=TOOL_SITE)
    site.pos = tool.placement.translation
    site.quat = _quat(tool.placement.rotation)

    obstacle_names: list[str] = []
    for i in range(n_obstacles):
        body = spec.worldbody.add_body(
            name=f"obstacle_{i}", mocap=True, pos=[OBSTACLE_PARK_M, 0.0, 0.0]
        )
        geom_name = f"obstacle_{i}"
        obstacle_names.append(geom_name)
        body.add_geom(
            name=geom_name,
            type=mujoco.mjtGeom.mjGEOM_SPHERE,
            size=[_INITIAL_RADIUS_M, 0.0, 0.0],
            contype=_OBSTACLE_BIT,
            conaffinity=_ROBOT_BIT,
            group=2,
        )

    model = spec.compile()
    model.opt.gravity[:] = 0.0
    obstacle_ids = _geom_ids(model, obstacle_names)
    mocap_ids = np.array(
        [model.body_mocapid[model.geom_bodyid[g]] for g in obstacle_ids], dtype=np.intp
    )
    robot_ids = _geom_ids(model, robot_names)
    for ids in (obstacle_ids, mocap_ids, robot_ids):
        ids.setflags(write=False)
    return MujocoRobot(
        model=model,
        joint_names=tuple(model.joint(j).name for j in range(model.njnt)),
        tool_site=TOOL_SITE,
        geometry=geometry,
        robot_geom_names=tuple(robot_names),
        robot_geom_ids=robot_ids,
        obstacle_geom_names=tuple(obstacle_names),
        obstacle_geom_ids=obstacle_ids,
        obstacle_mocap_ids=mocap_ids,
    )


def _geom_ids(model: mujoco.MjModel, names: list[str]) -> np.ndarray:
    return np.array(
        [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, g) for g in names], dtype=np.intp
    )


def _as_slice(ids: np.ndarray) -> slice | np.ndarray:
    """A slice for consecutive ids (a view of the array it indexes), else the ids."""
    if len(ids) == 0:
        return slice(0, 0)
    start = int(ids[0])
    if np.array_equal(ids, np.arange(start, start + len(ids))):
        return slice(start, start + len(ids))
    return ids


def _robot_geom(body: mujoco.MjsBody, name: str) -> mujoco.MjsGeom:
    return body.add_geom(name=name, contype=_ROBOT_BIT, conaffinity=_OBSTACLE_BIT, group=1)


def _set_segment(geom: mujoco.MjsGeom, a: np.ndarray, b: np.ndarray, radius_m: float) -> None:
    """A capsule ``a -> b`` (body frame), or a sphere at ``a`` when ``a == b``."""
    if np.linalg.norm(b - a) <= _SPHERE_TOL_M:
        geom.type = mujoco.mjtGeom.mjGEOM_SPHERE
        geom.pos = a
    else:
        geom.type = mujoco.mjtGeom.mjGEOM_CAPSULE
        geom.fromto = np.concatenate([a, b])
    geom.size = [radius_m, 0.0, 0.0]


def _add_regions(robot: RobotModel, bodies: dict[int, mujoco.MjsBody]) -> list[str]:
    """One geom per safety region on the body that carries it; returns the geom names."""
    pin_model, pin_data = robot.model, robot.data
    a_world, b_world = robot.region_segments()
    names: list[str] = []
    for k, name in enumerate(robot.region_names):
        joint = pin_model.frames[pin_model.getFrameId(robot.region_frames[k])].parentJoint
        oMi = pin_data.oMi[joint]
        geom_name = f"region_{name}"
        names.append(geom_name)
        _set_segment(
            _robot_geom(bodies[joint], geom_name),
            oMi.actInv(np.array(a_world[k])),
            oMi.actInv(np.array(b_world[k])),
            robot.region_radius_m[k],
        )
    return names


def _moving_bodies(spec: mujoco.MjSpec) -> list[mujoco.MjsBody]:
    """Bodies moved by a joint (theirs or an ancestor's), in depth-first (body id) order."""
    out: list[mujoco.MjsBody] = []

    def walk(body: mujoco.MjsBody, moving: bool) -> None:
        for child in body.bodies:
            child_moving = moving or len(child.joints) > 0
            if child_moving:
                out.append(child)
            walk(child, child_moving)

    walk(spec.worldbody, False)
    return out


def _link_capsules(
    spec: mujoco.MjSpec, robot: RobotModel, bodies: dict[int, mujoco.MjsBody]
) -> list[str]:
    """The URDF's collision geoms of moving links as capsules (spheres kept), the fixed
    base's dropped, the tool's bodies added on the flange's link; returns the geom names.

    Raises:
        RobotConfigError: A moving link has a collision geom of another type.
    """
    moving = _moving_bodies(spec)
    moving_ids = {id(b) for b in moving}
    for body in spec.bodies:
        if id(body) not in moving_ids:
            for geom in list(body.geoms):
                spec.delete(geom)
    names: list[str] = []
    allowed = (mujoco.mjtGeom.mjGEOM_CYLINDER, mujoco.mjtGeom.mjGEOM_SPHERE)
    for body in moving:
        for i, geom in enumerate(body.geoms):
            if geom.type not in allowed:
                raise RobotConfigError(
                    f"link {body.name!r}: collision geom {i} is a {geom.type.name}; the "
                    "MuJoCo model with geometry='links' takes cylinders and spheres",
                    field=f"{body.name}.collision",
                    value=geom.type.name,
                    valid=("cylinder", "sphere"),
                )
            if geom.type == mujoco.mjtGeom.mjGEOM_CYLINDER:
                geom.type = mujoco.mjtGeom.mjGEOM_CAPSULE  # size = (radius, half-length)
            geom.name = f"link_{body.name}_{i}"
            geom.contype, geom.conaffinity, geom.group = _ROBOT_BIT, _OBSTACLE_BIT, 1
            names.append(geom.name)
    if robot.tool is not None and robot.tool.bodies:
        pin_model = robot.model
        flange = pin_model.frames[pin_model.getFrameId(robot.flange_frame)]
        for part in robot.tool.bodies:
            geom_name = f"tool_{part.name}"
            names.append(geom_name)
            _set_segment(
                _robot_geom(bodies[flange.parentJoint], geom_name),
                flange.placement.act(np.array(part.a_m)),
                flange.placement.act(np.array(part.b_m)),
                part.radius_m,
            )
    return names


def _quat(R: np.ndarray) -> np.ndarray:
    """(4,) unit quaternion (w, x, y, z) of a rotation matrix."""
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(R, dtype=float).ravel())
    return quat


def _bodies_by_joint(spec: mujoco.MjSpec, robot: RobotModel) -> dict[int, mujoco.MjsBody]:
    """Map every pinocchio joint index (0 = universe) to the MuJoCo body it moves.

    Checks that MuJoCo's joints are exactly the robot's, in the robot's order, and sets
    their ranges to the robot's position limits.

    Raises:
        RobotConfigError: The joint sets or orders differ.
    """
    owner: dict[str, mujoco.MjsBody] = {}
    order: list[str] = []
    for body in spec.bodies:
        for joint in body.joints:
            owner[joint.name] = body
            order.append(joint.name)
    if tuple(order) != robot.joint_names:
        raise RobotConfigError(
            f"the URDF's movable joints ({join_names(order)}) are not the robot's "
            f"({join_names(robot.joint_names)}); locked or reordered joints are not supported "
            "by the MuJoCo model",
            field="joints",
            value=tuple(order),
            valid=robot.joint_names,
        )
    bodies: dict[int, mujoco.MjsBody] = {0: spec.worldbody}
    pin_model = robot.model
    for i, name in enumerate(robot.joint_names):
        joint = spec.joint(name)
        joint.range = [robot.q_min_rad[i], robot.q_max_rad[i]]
        joint.limited = mujoco.mjtLimited.mjLIMITED_TRUE
        bodies[pin_model.getJointId(name)] = owner[name]
    return bodies


def _reroot(spec: mujoco.MjSpec, robot: RobotModel) -> None:
    """Make the world frame the robot's base frame when the URDF root is another link.

    Every top-level body is moved by ``T_base_root``. A no-op when the base frame is the
    URDF root link or is fixed to it with the identity.

    Raises:
        RobotConfigError: The base frame is not a link of the URDF.
    """
    tops = list(spec.worldbody.bodies)
    if len(tops) == 1 and tops[0].name == robot.base_frame:
        return
    if spec.body(robot.base_frame) is None:
        raise RobotConfigError(
            f"base_frame {robot.base_frame!r} is not a link of the URDF",
            field="base_frame",
            value=robot.base_frame,
        )
    probe = spec.copy()
    probe.compiler.fusestatic = False
    model = probe.compile()
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    base = model.body(robot.base_frame).id
    R_root_base = data.xmat[base].reshape(3, 3).copy()
    p_root_base = data.xpos[base].copy()
    if np.allclose(R_root_base, np.eye(3), atol=1e-15) and np.allclose(p_root_base, 0.0):
        return
    R_base_root = R_root_base.T
    for body in tops:
        R_root_body = np.empty(9)
        mujoco.mju_quat2Mat(R_root_body, np.asarray(body.quat, dtype=float))
        body.pos = R_base_root @ (np.asarray(body.pos, dtype=float) - p_root_base)
        body.quat = _quat(R_base_root @ R_root_body.reshape(3, 3))

"""Load a robot: a URDF plus a ``robot.toml`` (shipped robots, or any directory).

``robot.toml`` (units are in the key names; angles may be given in ``_deg`` or ``_rad``)::

    name = "ur5"                          # optional, default: the directory name
    urdf = "ur5.urdf"                     # next to robot.toml
    base_frame = "base"                   # becomes the world frame (fixed to the URDF root)
    flange_frame = "tool0"
    joints = ["shoulder_pan_joint", ...]  # optional: the controlled joints, in chain order;
                                          # any other URDF joint is locked at 0
    q_home_deg = [0, -90, 90, -90, -90, 0]

    [limits]                              # scalars or one value per joint
    q_min_deg = -360                      # optional: default the URDF's
    q_max_deg = 360                       # optional: default the URDF's
    dq_max_rad_s = 3.14                   # optional: default the URDF's
    ddq_max_rad_s2 = 4.0                  # required (not in URDF)

    [tools.gripper_210mm]                 # optional, any number
    xyz_m = [0, 0, 0.210]                 # tool point in the flange frame
    rpy_deg = [0, 0, 0]                   # optional
    description = "..."

    [[tools.gripper_210mm.bodies]]        # optional: the tool's physical geometry, in the
    name = "body"                         # flange frame: a flat-ended cylinder a_m -> b_m
    a_m = [0, 0, 0]                       # ("tool" = the tool point), or a sphere
    b_m = "tool"                          # (center_m); radius_m > 0
    radius_m = 0.05

    [[tools.gripper_210mm.regions]]       # the tool's safety regions, in the flange frame,
    name = "gripper"                      # appended after the robot's [[regions]]; keys as
    a_m = [0, 0, 0]                       # in [[regions]] without "frame". Every body must
    b_m = "tool"                          # lie inside the regions riding on the flange's
    radius_m = 0.08                       # link, else the tool does not load.

    [[regions]]                           # safety regions (capsules or spheres)
    name = "F-G"
    frame = "wrist_3_link"                # the link both endpoints are given in
    a_m = [0, 0, 0]
    b_m = "tool"                          # "tool" = the tool point (flange without tool)
    radius_m = 0.06
    # a sphere: center_m = [x, y, z] (or "tool") instead of a_m / b_m

The last region is the tool region: veer reads ``region_radius_m[-1]`` as the radius
around the tool point (the shipped robots' regions end at the flange, their tools'
regions at the tool point).
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from importlib import resources
from importlib.resources.abc import Traversable
from pathlib import Path

import numpy as np
import pinocchio as pin

from robots.errors import RobotConfigError, join_names
from robots.model import TOOL, Endpoint, RegionSpec, RobotModel, ToolBody, ToolSpec

ROBOT_PACKAGES: Mapping[str, str] = {"iiwa14": "robots.iiwa14", "ur5": "robots.ur5"}
"""Robots shipped with veer: name -> package holding robot.toml and the URDF."""

NO_TOOL = "none"
"""Tool name meaning "no tool: the tool point is the flange"."""

CONFIG_FILE = "robot.toml"

_TOP_KEYS = (
    "name",
    "description",
    "urdf",
    "base_frame",
    "flange_frame",
    "joints",
    "q_home_deg",
    "q_home_rad",
    "limits",
    "tools",
    "regions",
)
_LIMIT_KEYS = (
    "q_min_deg",
    "q_min_rad",
    "q_max_deg",
    "q_max_rad",
    "dq_max_deg_s",
    "dq_max_rad_s",
    "ddq_max_deg_s2",
    "ddq_max_rad_s2",
)
_TOOL_KEYS = ("description", "xyz_m", "rpy_deg", "rpy_rad", "bodies", "regions")
_REGION_KEYS = ("name", "frame", "a_m", "b_m", "center_m", "radius_m")
_TOOL_REGION_KEYS = ("name", "a_m", "b_m", "center_m", "radius_m")
_TOOL_BODY_KEYS = ("name", "a_m", "b_m", "center_m", "radius_m")
_COVER_TOL_M = 1e-9
"""A tool body's point may lie this far outside every region (rounding only), m."""
_DEG = math.pi / 180.0


def available_robots() -> tuple[str, ...]:
    """Names of the robots shipped with veer, sorted."""
    return tuple(sorted(ROBOT_PACKAGES))


def load_robot(name_or_path: str | Path, *, tool: str | None = None) -> RobotModel:
    """Load a shipped robot by name, or any robot from a directory.

    Args:
        name_or_path: ``"ur5"``, ``"iiwa14"``, or a directory holding ``robot.toml`` and
            the URDF it names (a path to the ``robot.toml`` itself is accepted too).
        tool: None or ``"none"`` = tool point at the flange; else a tool declared in
            the robot's ``robot.toml`` (UR5 and iiwa14 ship ``"gripper_210mm"``).

    Returns:
        The robot, updated at its home pose.

    Raises:
        RobotConfigError: Unknown robot, tool, frame or joint, or a ``robot.toml`` entry
            that is missing or malformed; the message names it and lists valid choices.
    """
    root, default_name = _resolve(name_or_path)
    config_file = root / CONFIG_FILE
    source = Path(str(config_file))
    try:
        config = tomllib.loads(config_file.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise RobotConfigError(f"invalid TOML: {exc}", field=CONFIG_FILE, source=source) from exc
    return _build(config, root, default_name, tool, source)


def _resolve(name_or_path: str | Path) -> tuple[Traversable, str]:
    """The directory (or package) holding robot.toml, and the robot's default name."""
    if isinstance(name_or_path, str) and name_or_path in ROBOT_PACKAGES:
        return resources.files(ROBOT_PACKAGES[name_or_path]), name_or_path
    path = Path(name_or_path)
    if path.is_file() and path.name == CONFIG_FILE:
        path = path.parent
    if path.is_dir():
        if not (path / CONFIG_FILE).is_file():
            raise RobotConfigError(
                f"directory {str(path)!r} has no {CONFIG_FILE}",
                field="robot",
                value=str(name_or_path),
                valid=available_robots(),
            )
        return path, path.resolve().name
    raise RobotConfigError(
        f"unknown robot {str(name_or_path)!r}: valid names are "
        f"{join_names(available_robots())}, or a directory containing {CONFIG_FILE}",
        field="robot",
        value=str(name_or_path),
        valid=available_robots(),
    )


class _Reader:
    """Typed access to one robot.toml, with errors that name the field and the file."""

    def __init__(self, source: Path) -> None:
        self.source = source

    def error(self, message: str, **kwargs: object) -> RobotConfigError:
        return RobotConfigError(message, source=self.source, **kwargs)  # type: ignore[arg-type]

    def check_keys(self, table: Mapping[str, object], valid: tuple[str, ...], where: str) -> None:
        unknown = sorted(set(table) - set(valid))
        if unknown:
            prefix = f"{where}." if where else ""
            raise self.error(
                f"unknown key {prefix}{unknown[0]}; valid keys{' in ' + where if where else ''} "
                f"are {join_names(sorted(valid))}",
                field=f"{prefix}{unknown[0]}",
                value=unknown[0],
                valid=sorted(valid),
            )

    def require(self, table: Mapping[str, object], key: str, where: str = "") -> object:
        if key not in table:
            name = f"{where}.{key}" if where else key
            raise self.error(f"missing required field {name!r}", field=name)
        return table[key]

    def string(self, table: Mapping[str, object], key: str, where: str = "") -> str:
        value = self.require(table, key, where)
        if not isinstance(value, str) or not value:
            name = f"{where}.{key}" if where else key
            raise self.error(f"{name} must be a non-empty string, got {value!r}", field=name)
        return value

    def table(self, config: Mapping[str, object], key: str) -> Mapping[str, object]:
        value = config.get(key, {})
        if not isinstance(value, dict):
            raise self.error(f"{key} must be a table, got {value!r}", field=key)
        return value

    def numbers(self, value: object, name: str, size: int | None) -> np.ndarray:
        """A finite float vector; a scalar is broadcast when ``size`` is given."""
        is_number = isinstance(value, int | float) and not isinstance(value, bool)
        if is_number and size is not None:
            out = np.full(size, float(value))
        elif isinstance(value, list) and all(
            isinstance(x, int | float) and not isinstance(x, bool) for x in value
        ):
            out = np.array(value, dtype=float)
        else:
            raise self.error(f"{name} must be a list of numbers, got {value!r}", field=name)
        if size is not None and out.shape != (size,):
            raise self.error(
                f"{name} must have {size} values (or one for all), got {out.size}",
                field=name,
                value=value,
            )
        if not np.isfinite(out).all():
            raise self.error(f"{name} must be finite, got {value!r}", field=name, value=value)
        return out

    def in_units(
        self,
        table: Mapping[str, object],
        stem: str,
        units: Mapping[str, float],
        size: int | None,
        where: str = "",
    ) -> np.ndarray | None:
        """``stem_<unit>`` converted to SI (first unit of ``units``), or None when absent."""
        prefix = f"{where}." if where else ""
        present = [f"{stem}_{unit}" for unit in units if f"{stem}_{unit}" in table]
        if len(present) > 1:
            raise self.error(
                f"give only one of {join_names(prefix + key for key in present)}",
                field=prefix + present[0],
            )
        if not present:
            return None
        key = present[0]
        scale = units[key[len(stem) + 1 :]]
        return self.numbers(table[key], prefix + key, size) * scale


def _build(
    config: Mapping[str, object],
    root: Traversable,
    default_name: str,
    tool: str | None,
    source: Path,
) -> RobotModel:
    read = _Reader(source)
    read.check_keys(config, _TOP_KEYS, "")
    name = config.get("name", default_name)
    if not isinstance(name, str) or not name:
        raise read.error(f"name must be a non-empty string, got {name!r}", field="name")

    urdf_name = read.string(config, "urdf")
    base_frame = read.string(config, "base_frame")
    flange_frame = read.string(config, "flange_frame")
    limits = read.table(config, "limits")
    read.check_keys(limits, _LIMIT_KEYS, "limits")
    tools = read.table(config, "tools")
    regions_raw = read.require(config, "regions")
    if not isinstance(regions_raw, list) or not all(isinstance(r, dict) for r in regions_raw):
        raise read.error(
            "regions must be an array of tables ([[regions]])", field="regions", value=regions_raw
        )

    urdf_file = root / urdf_name
    if not urdf_file.is_file():
        raise read.error(
            f"urdf file {urdf_name!r} not found next to {CONFIG_FILE}",
            field="urdf",
            value=urdf_name,
        )
    urdf_xml = urdf_file.read_text(encoding="utf-8")
    try:
        model = pin.buildModelFromXML(urdf_xml)
    except (ValueError, RuntimeError) as exc:
        raise read.error(f"cannot parse {urdf_name}: {exc}", field="urdf", value=urdf_name) from exc
    model = _select_joints(model, config.get("joints"), read)
    n = model.nq

    angle = {"rad": 1.0, "deg": _DEG}
    q_home = read.in_units(config, "q_home", angle, n)
    if q_home is None:
        raise read.error(
            "missing required field 'q_home_deg' (or 'q_home_rad')", field="q_home_deg"
        )
    ddq_max = read.in_units(limits, "ddq_max", {"rad_s2": 1.0, "deg_s2": _DEG}, n, "limits")
    if ddq_max is None:
        raise read.error(
            "missing required field 'limits.ddq_max_rad_s2' (or 'limits.ddq_max_deg_s2'): "
            "acceleration limits are not in the URDF",
            field="limits.ddq_max_rad_s2",
        )

    regions = [_region(f"regions[{i}]", raw, read) for i, raw in enumerate(regions_raw)]
    tool_spec, tool_regions = _select_tool(tools, tool, name, flange_frame, read)
    taken = {r.name for r in regions}
    for i, spec in enumerate(tool_regions):
        if spec.name in taken:
            where = f"tools.{tool}.regions[{i}].name"
            raise read.error(
                f"{where}: region name {spec.name!r} is already used; region names must be "
                f"unique (taken: {join_names(sorted(taken))})",
                field=where,
                value=spec.name,
            )
        taken.add(spec.name)
    robot = RobotModel(
        model,
        name=name,
        base_frame=base_frame,
        flange_frame=flange_frame,
        q_min_rad=read.in_units(limits, "q_min", angle, n, "limits"),
        q_max_rad=read.in_units(limits, "q_max", angle, n, "limits"),
        dq_max_rad_s=read.in_units(limits, "dq_max", {"rad_s": 1.0, "deg_s": _DEG}, n, "limits"),
        ddq_max_rad_s2=ddq_max,
        q_home_rad=q_home,
        tool=tool_spec,
        tool_names=tuple(sorted(tools)),
        urdf_path=Path(str(urdf_file)) if isinstance(urdf_file, Path) else None,
        source=source,
        regions=[*regions, *tool_regions],
    )
    if tool_spec is not None:
        _check_tool_covered(robot, tool_spec, read)
    return robot


def _select_joints(model: pin.Model, joints: object, read: _Reader) -> pin.Model:
    """Keep the listed joints (in chain order); lock every other joint at 0."""
    if joints is None:
        return model
    all_joints = list(model.names)[1:]
    if not isinstance(joints, list) or not all(isinstance(j, str) for j in joints) or not joints:
        raise read.error("joints must be a non-empty list of joint names", field="joints")
    unknown = [j for j in joints if j not in all_joints]
    if unknown:
        raise read.error(
            f"joints: unknown joint {unknown[0]!r}; valid joints are {join_names(all_joints)}",
            field="joints",
            value=unknown[0],
            valid=all_joints,
        )
    in_chain_order = [j for j in all_joints if j in joints]
    if in_chain_order != joints:
        raise read.error(
            f"joints must be listed in the URDF's chain order: {join_names(in_chain_order)}",
            field="joints",
            value=tuple(joints),
            valid=in_chain_order,
        )
    locked = [model.getJointId(j) for j in all_joints if j not in joints]
    if not locked:
        return model
    return pin.buildReducedModel(model, locked, pin.neutral(model))


def _select_tool(
    tools: Mapping[str, object], tool: str | None, robot: str, flange_frame: str, read: _Reader
) -> tuple[ToolSpec | None, list[RegionSpec]]:
    """The selected tool and its safety regions (in the flange frame), or (None, [])."""
    if tool is None or tool == NO_TOOL:
        return None, []
    valid = (*sorted(tools), NO_TOOL)
    if tool not in tools:
        raise RobotConfigError(
            f"unknown tool {tool!r} for robot {robot!r}: valid tools are {join_names(valid)}",
            field="tool",
            value=tool,
            valid=valid,
            source=read.source,
        )
    where = f"tools.{tool}"
    raw = tools[tool]
    if not isinstance(raw, dict):
        raise read.error(f"{where} must be a table", field=where)
    read.check_keys(raw, _TOOL_KEYS, where)
    xyz = read.numbers(read.require(raw, "xyz_m", where), f"{where}.xyz_m", 3)
    rpy = read.in_units(raw, "rpy", {"rad": 1.0, "deg": _DEG}, 3, where)
    T = np.eye(4)
    T[:3, :3] = pin.rpy.rpyToMatrix(*(np.zeros(3) if rpy is None else rpy))
    T[:3, 3] = xyz
    description = raw.get("description", "")

    bodies = []
    for i, body in enumerate(_array_of_tables(raw, "bodies", where, read)):
        at = f"{where}.bodies[{i}]"
        read.check_keys(body, _TOOL_BODY_KEYS, at)
        a, b = _axis(body, at, read)
        a, b = (tuple(xyz) if p == TOOL else p for p in (a, b))
        radius = _radius(body, at, read, positive=True)
        bodies.append(ToolBody(name=read.string(body, "name", at), a_m=a, b_m=b, radius_m=radius))
    _check_unique([b.name for b in bodies], f"{where}.bodies", read)

    regions = []
    for i, region in enumerate(_array_of_tables(raw, "regions", where, read)):
        at = f"{where}.regions[{i}]"
        read.check_keys(region, _TOOL_REGION_KEYS, at)
        regions.append(_region(at, {**region, "frame": flange_frame}, read))
    _check_unique([r.name for r in regions], f"{where}.regions", read)
    if bodies and not regions:
        raise read.error(
            f"{where}.regions: missing; a tool with bodies needs safety regions that cover "
            "them ([[" + where + ".regions]])",
            field=f"{where}.regions",
        )
    spec = ToolSpec(
        name=tool,
        T_flange_tool=T,
        description=str(description),
        bodies=tuple(bodies),
        region_names=tuple(r.name for r in regions),
    )
    return spec, regions


def _array_of_tables(
    raw: Mapping[str, object], key: str, where: str, read: _Reader
) -> list[Mapping[str, object]]:
    value = raw.get(key, [])
    if not isinstance(value, list) or not all(isinstance(x, dict) for x in value):
        raise read.error(
            f"{where}.{key} must be an array of tables ([[{where}.{key}]])",
            field=f"{where}.{key}",
            value=value,
        )
    return value


def _check_unique(names: list[str], where: str, read: _Reader) -> None:
    repeated = sorted({x for x in names if names.count(x) > 1})
    if repeated:
        raise read.error(
            f"{where}: names must be unique; repeated: {join_names(repeated)}",
            field=where,
            value=tuple(repeated),
        )


def _check_tool_covered(robot: RobotModel, tool: ToolSpec, read: _Reader) -> None:
    """Every tool body lies inside the regions that ride on the flange's link.

    Those regions move rigidly with the tool, so one pose decides it for every pose.

    Raises:
        RobotConfigError: ``tools.<name>.bodies[i]`` sticks out; the message gives the
            first uncovered point in the flange frame and by how much it sticks out.
    """
    model = robot.model
    flange_joint = model.frames[model.getFrameId(robot.flange_frame)].parentJoint
    rigid = [
        k
        for k, frame in enumerate(robot.region_frames)
        if model.frames[model.getFrameId(frame)].parentJoint == flange_joint
    ]
    T_flange_world = np.linalg.inv(robot.T_world_frame(robot.flange_frame))
    a_w, b_w = robot.region_segments()
    a = a_w[rigid] @ T_flange_world[:3, :3].T + T_flange_world[:3, 3]
    b = b_w[rigid] @ T_flange_world[:3, :3].T + T_flange_world[:3, 3]
    radius = robot.region_radius_m[rigid]
    for i, body in enumerate(tool.bodies):
        points = body_surface_points(body)
        outside = np.full(len(points), np.inf)
        for k in range(len(rigid)):
            outside = np.minimum(outside, segment_distance(points, a[k], b[k]) - radius[k])
        worst = int(np.argmax(outside))
        if outside[worst] > _COVER_TOL_M:
            where = f"tools.{tool.name}.bodies[{i}]"
            names = [robot.region_names[k] for k in rigid]
            raise read.error(
                f"{where} ({body.name!r}): point {np.round(points[worst], 4).tolist()} m "
                f"(flange frame) lies {outside[worst] * 1e3:.1f} mm outside every region on "
                f"the flange's link ({join_names(names)}); add {where.rsplit('.', 1)[0]}"
                ".regions or grow their radius_m",
                field=where,
                value=body.name,
                valid=names,
            )


def segment_distance(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(P,) distance of each point to the segment a -> b (a point when a == b), m.

    Args:
        points: (P, 3) points, m.
        a, b: (3,) segment endpoints, m.
    """
    ab = b - a
    length2 = float(ab @ ab)
    if length2 == 0.0:
        return np.linalg.norm(points - a, axis=1)
    t = np.clip((points - a) @ ab / length2, 0.0, 1.0)
    return np.linalg.norm(points - (a + t[:, None] * ab), axis=1)


def body_surface_points(body: ToolBody, n_around: int = 48, n_along: int = 41) -> np.ndarray:
    """(P, 3) points on a tool body's surface and axis, in the body's frame, m.

    Cylinder: rings at ``n_along`` stations along the axis (ends included), the two end
    discs (rings at 1/4, 1/2, 3/4 of the radius) and the axis itself. Sphere: a
    latitude-longitude grid. Enough for a covering check of capsules and spheres, whose
    distance to the body surface varies smoothly between the samples.
    """
    theta = np.linspace(0.0, 2.0 * np.pi, n_around, endpoint=False)
    a = np.asarray(body.a_m)
    b = np.asarray(body.b_m)
    r = body.radius_m
    if body.is_sphere:
        phi = np.linspace(0.0, np.pi, n_along)
        ring = np.stack(np.meshgrid(theta, phi), axis=-1).reshape(-1, 2)
        unit = np.column_stack(
            [
                np.sin(ring[:, 1]) * np.cos(ring[:, 0]),
                np.sin(ring[:, 1]) * np.sin(ring[:, 0]),
                np.cos(ring[:, 1]),
            ]
        )
        return a + r * unit
    axis = (b - a) / np.linalg.norm(b - a)
    helper = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(axis, helper)
    u /= np.linalg.norm(u)
    v = np.cross(axis, u)
    circle = np.outer(np.cos(theta), u) + np.outer(np.sin(theta), v)  # (n_around, 3)
    s = np.linspace(0.0, 1.0, n_along)
    centres = a + s[:, None] * (b - a)  # (n_along, 3)
    side = (centres[:, None, :] + r * circle[None]).reshape(-1, 3)
    discs = [c + f * r * circle for c in (a, b) for f in (0.25, 0.5, 0.75)]
    return np.vstack([side, *discs, centres])


def _endpoint(raw: Mapping[str, object], key: str, where: str, read: _Reader) -> Endpoint:
    value = read.require(raw, key, where)
    if value == TOOL:
        return TOOL
    return tuple(read.numbers(value, f"{where}.{key}", 3))  # type: ignore[return-value]


def _axis(raw: Mapping[str, object], where: str, read: _Reader) -> tuple[Endpoint, Endpoint]:
    """(a, b) of a capsule / cylinder, or (c, c) of a sphere (``center_m``)."""
    if "center_m" in raw:
        if "a_m" in raw or "b_m" in raw:
            raise read.error(
                f"{where}: give either center_m (sphere) or a_m and b_m (capsule)",
                field=f"{where}.center_m",
                valid=("center_m", "a_m and b_m"),
            )
        a = _endpoint(raw, "center_m", where, read)
        return a, a
    return _endpoint(raw, "a_m", where, read), _endpoint(raw, "b_m", where, read)


def _radius(raw: Mapping[str, object], where: str, read: _Reader, *, positive: bool) -> float:
    radius = read.require(raw, "radius_m", where)
    field_name = f"{where}.radius_m"
    if not isinstance(radius, int | float) or isinstance(radius, bool) or not math.isfinite(radius):
        raise read.error(f"{field_name} must be a finite number, got {radius!r}", field=field_name)
    if positive and radius <= 0.0:
        raise read.error(f"{field_name} must be > 0, got {radius}", field=field_name, value=radius)
    if radius < 0.0:
        raise read.error(f"{field_name} must be >= 0, got {radius}", field=field_name, value=radius)
    return float(radius)


def _region(where: str, raw: Mapping[str, object], read: _Reader) -> RegionSpec:
    read.check_keys(raw, _REGION_KEYS, where)
    name = read.string(raw, "name", where)
    frame = read.string(raw, "frame", where)
    a, b = _axis(raw, where, read)
    radius = _radius(raw, where, read, positive=False)
    return RegionSpec(name=name, frame=frame, a_m=a, b_m=b, radius_m=radius)

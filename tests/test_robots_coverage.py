"""The safety regions cover the whole moving robot and its tool.

Every point sampled on a moving link's URDF collision geometry (``<collision>`` cylinders,
boxes, spheres, parsed here with ``xml.etree``, placed with the link frame from pinocchio)
and on the tool's bodies (``[[tools.<name>.bodies]]``) must lie inside some safety region
(distance to the region's axis segment <= its radius), at random joint configurations,
on both robots, with and without the 210 mm gripper. The static base link (fixed to the
world: ``iiwa_link_0``, UR5 ``base_link``) is not covered by design and is excluded.

Also: the loader's errors for the tool keys (``bodies``, ``regions``).
"""

from __future__ import annotations

import re
import shutil
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from robots import RobotConfigError, RobotModel, load_robot
from robots.loader import segment_distance
from robots.model import ToolBody
from tasks.geometry import region_distances
from tasks.obstacles import ObstacleSet

ROBOTS_DIR = Path(__file__).resolve().parents[1] / "robots"
TOOLS = (None, "gripper_210mm")
STATIC_BASE = {"ur5": {"base_link"}, "iiwa14": {"iiwa_link_0"}}
N_CONFIGS = 12
TOL_M = 1e-9


@dataclass(frozen=True)
class Body:
    """Sample points of one collision body, in its link's frame."""

    link: str
    points: np.ndarray  # (P, 3), m


def _cylinder(radius: float, length: float, n_around: int = 48, n_along: int = 25) -> np.ndarray:
    """(P, 3) points on the side, end discs and axis of a z-axis cylinder centred at 0."""
    theta = np.linspace(0.0, 2.0 * np.pi, n_around, endpoint=False)
    ring = np.column_stack([np.cos(theta), np.sin(theta), np.zeros_like(theta)])
    pts = []
    for z in np.linspace(-length / 2, length / 2, n_along):
        pts.append(radius * ring + [0.0, 0.0, z])
        pts.append([[0.0, 0.0, z]])
    for z in (-length / 2, length / 2):
        for f in (0.25, 0.5, 0.75):
            pts.append(f * radius * ring + [0.0, 0.0, z])
    return np.vstack(pts)


def _box(size: np.ndarray, n: int = 9) -> np.ndarray:
    """(P, 3) points on the faces of an axis-aligned box centred at 0."""
    grid = np.linspace(-0.5, 0.5, n)
    u, v = (g.ravel() for g in np.meshgrid(grid, grid))
    faces = []
    for axis in range(3):
        for side in (-0.5, 0.5):
            face = np.empty((u.size, 3))
            others = [i for i in range(3) if i != axis]
            face[:, axis] = side
            face[:, others[0]] = u
            face[:, others[1]] = v
            faces.append(face * size)
    return np.vstack(faces)


def _sphere(radius: float, n: int = 24) -> np.ndarray:
    theta, phi = np.meshgrid(np.linspace(0, 2 * np.pi, n), np.linspace(0, np.pi, n // 2))
    x = (np.sin(phi) * np.cos(theta)).ravel()
    y = (np.sin(phi) * np.sin(theta)).ravel()
    unit = np.column_stack([x, y, np.cos(phi).ravel()])
    return radius * unit


def _floats(text: str | None, default: str) -> np.ndarray:
    return np.array([float(x) for x in (text or default).split()])


def urdf_collision_bodies(urdf: Path) -> list[Body]:
    """Every ``<collision>`` primitive of a URDF, sampled, in its link's frame."""
    bodies = []
    for link in ET.parse(urdf).getroot().findall("link"):
        for collision in link.findall("collision"):
            origin = collision.find("origin")
            xyz = _floats(None if origin is None else origin.get("xyz"), "0 0 0")
            rpy = _floats(None if origin is None else origin.get("rpy"), "0 0 0")
            geometry = collision.find("geometry")
            assert geometry is not None
            (shape,) = list(geometry)
            if shape.tag == "cylinder":
                local = _cylinder(float(shape.get("radius")), float(shape.get("length")))
            elif shape.tag == "box":
                local = _box(_floats(shape.get("size"), ""))
            elif shape.tag == "sphere":
                local = _sphere(float(shape.get("radius")))
            else:
                raise AssertionError(f"{link.get('name')}: unsupported collision {shape.tag}")
            points = local @ pin.rpy.rpyToMatrix(*rpy).T + xyz
            bodies.append(Body(link.get("name"), points))
    return bodies


def tool_body_points(body: ToolBody) -> np.ndarray:
    """(P, 3) sample points of a tool body, in the flange frame (this file's own sampler)."""
    a, b = np.asarray(body.a_m), np.asarray(body.b_m)
    if body.is_sphere:
        return _sphere(body.radius_m) + a
    axis = (b - a) / np.linalg.norm(b - a)
    x = np.cross(axis, [1.0, 0.0, 0.0] if abs(axis[0]) < 0.9 else [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    R = np.column_stack([x, np.cross(axis, x), axis])
    local = _cylinder(body.radius_m, float(np.linalg.norm(b - a)))
    return local @ R.T + (a + b) / 2


def _is_static(robot: RobotModel, link: str) -> bool:
    return robot.model.frames[robot.model.getFrameId(link)].parentJoint == 0


def excess_m(robot: RobotModel, world_points: np.ndarray) -> np.ndarray:
    """(P,) how far each point lies outside the union of the regions, m (<= 0: inside)."""
    a, b = robot.region_segments()
    out = np.full(len(world_points), np.inf)
    for k, radius in enumerate(robot.region_radius_m):
        out = np.minimum(out, segment_distance(world_points, a[k], b[k]) - radius)
    return out


def _transform(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    return points @ T[:3, :3].T + T[:3, 3]


def worst_uncovered(robot: RobotModel, n_configs: int, seed: int) -> dict[str, float]:
    """Largest excess (m) per moving link and per tool body over random configurations."""
    bodies = [b for b in urdf_collision_bodies(robot.urdf_path) if not _is_static(robot, b.link)]
    tool_bodies = () if robot.tool is None else robot.tool.bodies
    rng = np.random.default_rng(seed)
    configs = [
        robot.q_home_rad,
        *(rng.uniform(robot.q_min_rad, robot.q_max_rad) for _ in range(n_configs)),
    ]
    worst: dict[str, float] = {}
    for q in configs:
        robot.update(q)
        for body in bodies:
            e = excess_m(robot, _transform(robot.T_world_frame(body.link), body.points))
            worst[body.link] = max(worst.get(body.link, -np.inf), float(e.max()))
        T_flange = robot.T_world_frame(robot.flange_frame)
        for body in tool_bodies:
            e = excess_m(robot, _transform(T_flange, tool_body_points(body)))
            key = f"tool:{body.name}"
            worst[key] = max(worst.get(key, -np.inf), float(e.max()))
    return worst


# ---------------------------------------------------------------------- coverage


@pytest.mark.parametrize("tool", TOOLS)
@pytest.mark.parametrize("name", ["ur5", "iiwa14"])
def test_regions_cover_every_moving_link_and_the_tool(name: str, tool: str | None) -> None:
    robot = load_robot(name, tool=tool)
    links = {b.link for b in urdf_collision_bodies(robot.urdf_path)}
    # The excluded static links are exactly the base link (fixed to the world).
    assert {link for link in links if _is_static(robot, link)} == STATIC_BASE[name]
    worst = worst_uncovered(robot, N_CONFIGS, seed=7)
    expected = links - STATIC_BASE[name]
    if tool is not None:
        expected |= {"tool:body"}
    assert set(worst) == expected
    print(
        f"\n{name} tool={tool}: worst excess per body (mm): "
        + ", ".join(f"{k} {v * 1e3:+.1f}" for k, v in sorted(worst.items()))
    )
    uncovered = {k: v for k, v in worst.items() if v > TOL_M}
    assert not uncovered, f"uncovered (m outside every region): {uncovered}"


def test_the_check_finds_an_uncovered_link(tmp_path: Path) -> None:
    """Shrinking the iiwa's link-1 capsule A0 leaves link 1 (and only it) uncovered."""
    directory = _copy_shipped("iiwa14", tmp_path)
    _edit(directory, r'(name = "A0".*?\nradius_m = )0\.07', r"\g<1>0.05")
    worst = worst_uncovered(load_robot(directory), 3, seed=1)
    assert worst["iiwa_link_1"] == pytest.approx(0.02, abs=1e-6)
    assert all(v <= TOL_M for k, v in worst.items() if k != "iiwa_link_1")


@pytest.mark.parametrize("name", ["ur5", "iiwa14"])
def test_region_counts_and_the_tool_region_is_last(name: str) -> None:
    bare = load_robot(name)
    tooled = load_robot(name, tool="gripper_210mm")
    assert len(bare.region_names) == {"ur5": 9, "iiwa14": 15}[name]
    assert tooled.region_names == (*bare.region_names, "gripper")
    assert tooled.tool is not None and tooled.tool.region_names == ("gripper",)
    # The tool region keeps the radius the tool point had before (F-G 0.06, E 0.08).
    assert tooled.region_radius_m[-1] == {"ur5": 0.06, "iiwa14": 0.08}[name]
    rng = np.random.default_rng(2)
    for _ in range(5):
        q = rng.uniform(bare.q_min_rad, bare.q_max_rad)
        tooled.update(q)
        bare.update(q)
        a, b = tooled.region_segments()
        np.testing.assert_allclose(a[-1], tooled.T_world_frame(tooled.flange_frame)[:3, 3])
        np.testing.assert_allclose(b[-1], tooled.T_world_tool()[:3, 3], atol=1e-12)
        # The robot's own regions do not move with the tool: they end at the flange.
        a0, b0 = bare.region_segments()
        np.testing.assert_allclose(a[:-1], a0, atol=1e-12)
        np.testing.assert_allclose(b[:-1], b0, atol=1e-12)


def test_iiwa_gripper_middle_is_seen_at_its_true_clearance() -> None:
    """The measured gap: a point 19 mm from the gripper body, 84 mm below the flange.

    Before, that part of the gripper's axis (38-130 mm below the flange) lay in no region
    and veer read 30 mm; now veer's distance is at most the physical clearance.
    """
    robot = load_robot("iiwa14", tool="gripper_210mm")
    robot.update(robot.q_home_rad)
    T = robot.T_world_frame(robot.flange_frame)
    body = robot.tool.bodies[0]
    gap_m = 0.019
    for depth_m in (0.038, 0.084, 0.130):
        for side in (T[:3, 0], T[:3, 1], -T[:3, 0]):
            p = T[:3, 3] + depth_m * T[:3, 2] + (body.radius_m + gap_m) * side
            obstacle = ObstacleSet.from_points(p[None], radius_m=np.array([0.0]))
            a, b = robot.region_segments()
            d = region_distances(a, b, robot.region_radius_m, obstacle).dist_m.min()
            assert d <= gap_m + 1e-9, (depth_m, d)


# ---------------------------------------------------------------------- loader: tool keys


def _copy_shipped(name: str, tmp_path: Path) -> Path:
    target = tmp_path / name
    shutil.copytree(ROBOTS_DIR / name, target, ignore=shutil.ignore_patterns("*.py", "__pycache__"))
    return target


def _edit(directory: Path, pattern: str, replacement: str) -> None:
    path = directory / "robot.toml"
    text, count = re.subn(pattern, replacement, path.read_text(), count=1, flags=re.DOTALL)
    assert count == 1, f"pattern {pattern!r} not found"
    path.write_text(text)


TOOL_REGION = r'(\[\[tools\.gripper_210mm\.regions\]\]\nname = "gripper"\n)'
TOOL_BODY = r'(\[\[tools\.gripper_210mm\.bodies\]\]\nname = "body"\n)'


@pytest.mark.parametrize(
    ("pattern", "replacement", "field", "message"),
    [
        (
            r"(\[\[tools\.gripper_210mm\.regions\]\].*?radius_m = )0\.08",
            r"\g<1>-0.01",
            "tools.gripper_210mm.regions[0].radius_m",
            "must be >= 0",
        ),
        (
            r"(\[\[tools\.gripper_210mm\.regions\]\].*?radius_m = )0\.08",
            r'\g<1>"big"',
            "tools.gripper_210mm.regions[0].radius_m",
            "must be a finite number",
        ),
        (
            r"(\[\[tools\.gripper_210mm\.bodies\]\].*?radius_m = )0\.05",
            r"\g<1>0",
            "tools.gripper_210mm.bodies[0].radius_m",
            "must be > 0",
        ),
        (
            TOOL_REGION,
            r'\g<1>frame = "iiwa_link_7"\n',
            "tools.gripper_210mm.regions[0].frame",
            "valid keys in tools.gripper_210mm.regions[0] are a_m, b_m, center_m, name, radius_m",
        ),
        (
            r"(xyz_m = \[0, 0, 0\.210\]\n)",
            r"\g<1>geometry = 0.05\n",
            "tools.gripper_210mm.geometry",
            "bodies, description, regions, rpy_deg, rpy_rad, xyz_m",
        ),
        (
            r'(\[\[tools\.gripper_210mm\.regions\]\]\nname = )"gripper"',
            r'\g<1>"E"',
            "tools.gripper_210mm.regions[0].name",
            "region name 'E' is already used",
        ),
        (
            r"(\[\[tools\.gripper_210mm\.bodies\]\].*?radius_m = )0\.05",
            r"\g<1>0.09",
            "tools.gripper_210mm.bodies[0]",
            "mm outside every region on the flange's link (C2, E, gripper)",
        ),
        (
            TOOL_REGION,
            r"\g<1>center_m = [0, 0, 0.1]\n",
            "tools.gripper_210mm.regions[0].center_m",
            "give either center_m (sphere) or a_m and b_m (capsule)",
        ),
        (
            r"\[\[tools\.gripper_210mm\.regions\]\].*?radius_m = 0\.08\n",
            "",
            "tools.gripper_210mm.regions",
            "a tool with bodies needs safety regions",
        ),
        (
            TOOL_BODY,
            r"\g<1>center_m = [0, 0, 0.1]\n",
            "tools.gripper_210mm.bodies[0].center_m",
            "give either center_m",
        ),
    ],
)
def test_tool_key_errors_name_the_field(
    tmp_path: Path, pattern: str, replacement: str, field: str, message: str
) -> None:
    directory = _copy_shipped("iiwa14", tmp_path)
    _edit(directory, pattern, replacement)
    load_robot(directory)  # the robot without the tool still loads
    with pytest.raises(RobotConfigError) as info:
        load_robot(directory, tool="gripper_210mm")
    assert info.value.field == field
    assert message in str(info.value)


def test_uncovered_tool_body_error_says_where_and_by_how_much(tmp_path: Path) -> None:
    directory = _copy_shipped("ur5", tmp_path)
    _edit(directory, r"(\[\[tools\.gripper_210mm\.bodies\]\].*?radius_m = )0\.05", r"\g<1>0.07")
    with pytest.raises(RobotConfigError) as info:
        load_robot(directory, tool="gripper_210mm")
    # The rim of the body's cylinder sticks out of the 0.06 m capsules by 10 mm.
    assert "lies 10.0 mm outside every region on the flange's link (F-G, gripper)" in str(
        info.value
    )
    assert info.value.valid == ("F-G", "gripper")


def test_tool_sphere_body_and_sphere_region_load(tmp_path: Path) -> None:
    directory = _copy_shipped("iiwa14", tmp_path)
    _edit(
        directory,
        TOOL_BODY + r"a_m = \[0, 0, 0\]\nb_m = \"tool\"\nradius_m = 0\.05",
        r'\g<1>center_m = "tool"' + "\nradius_m = 0.03",
    )
    _edit(
        directory,
        TOOL_REGION + r"a_m = \[0, 0, 0\]\nb_m = \"tool\"",
        r'\g<1>center_m = "tool"',
    )
    robot = load_robot(directory, tool="gripper_210mm")
    (body,) = robot.tool.bodies
    assert body.is_sphere and body.a_m == (0.0, 0.0, 0.21) and body.radius_m == 0.03
    a, b = robot.region_segments()
    np.testing.assert_array_equal(a[-1], b[-1])
    np.testing.assert_allclose(a[-1], robot.T_world_tool()[:3, 3])

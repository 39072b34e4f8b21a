"""The MuJoCo model's link geometry (``geometry="links"``) and its obstacle slots."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import mink
import mujoco
import numpy as np
import pytest

from robots import load_robot
from robots.errors import InputError
from robots.mujoco_model import OBSTACLE_PARK_M, ObstacleSlots, build_mujoco_model


def _urdf_cylinders(robot) -> dict[str, list[tuple[np.ndarray, np.ndarray, float]]]:
    """Per URDF link: its collision cylinders as (axis end a, axis end b, radius), link frame."""
    out: dict[str, list[tuple[np.ndarray, np.ndarray, float]]] = {}
    for link in ET.parse(robot.urdf_path).getroot().iter("link"):
        for col in link.iter("collision"):
            cyl = col.find("geometry/cylinder")
            if cyl is None:
                continue
            origin = col.find("origin")
            xyz = np.array([float(x) for x in origin.get("xyz").split()])
            rpy = [float(x) for x in origin.get("rpy").split()]
            quat = np.empty(4)
            mujoco.mju_euler2Quat(quat, np.array(rpy), "XYZ")
            R = np.empty(9)
            mujoco.mju_quat2Mat(R, quat)
            half = 0.5 * float(cyl.get("length")) * R.reshape(3, 3)[:, 2]
            out.setdefault(link.get("name"), []).append(
                (xyz - half, xyz + half, float(cyl.get("radius")))
            )
    return out


def test_links_model_has_one_capsule_per_moving_link_on_the_urdf_cylinder() -> None:
    robot = load_robot("iiwa14")
    mj = build_mujoco_model(robot, n_obstacles=4, geometry="links")
    model = mj.model
    data = mujoco.MjData(model)
    moving = [model.body(model.jnt_bodyid[j]).name for j in range(model.njnt)]
    assert len(mj.robot_geom_ids) == len(moving) == robot.nq == 7
    assert [model.body(model.geom_bodyid[g]).name for g in mj.robot_geom_ids] == moving
    assert np.all(model.geom_type[mj.robot_geom_ids] == mujoco.mjtGeom.mjGEOM_CAPSULE)
    assert model.ngeom == 7 + 4  # the fixed base's cylinder is dropped
    assert mj.region_geom_ids.size == 0
    cylinders = _urdf_cylinders(robot)
    rng = np.random.default_rng(5)
    for _ in range(10):
        q = rng.uniform(robot.q_min_rad, robot.q_max_rad)
        robot.update(q)
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        for g, link in zip(mj.robot_geom_ids, moving, strict=True):
            ((a, b, radius),) = cylinders[link]
            oMf = robot.data.oMf[robot.model.getFrameId(link)]
            want = np.array([oMf.act(a), oMf.act(b)])
            centre = data.geom_xpos[g]
            half = data.geom_xmat[g].reshape(3, 3)[:, 2] * model.geom_size[g, 1]
            got = np.array([centre - half, centre + half])
            if not np.allclose(got[0], want[0], atol=1e-9):
                got = got[::-1]
            np.testing.assert_allclose(got, want, atol=1e-9)
            assert model.geom_size[g, 0] == radius


@pytest.mark.parametrize(("name", "tool", "n_geoms"), [("iiwa14", None, 7), ("ur5", None, 8)])
def test_mink_keeps_every_link_obstacle_pair(name: str, tool: str | None, n_geoms: int) -> None:
    """contype/conaffinity let every link capsule meet every obstacle: mink drops none."""
    mj = build_mujoco_model(load_robot(name, tool=tool), n_obstacles=4, geometry="links")
    assert len(mj.robot_geom_names) == n_geoms  # the UR5 has two cylinders on two links
    limit = mink.CollisionAvoidanceLimit(
        mj.model, [(list(mj.robot_geom_names), list(mj.obstacle_geom_names))]
    )
    want = {
        (min(a, b), max(a, b))
        for a in mj.robot_geom_ids.tolist()
        for b in mj.obstacle_geom_ids.tolist()
    }
    assert len(limit.geom_id_pairs) == n_geoms * 4
    assert set(limit.geom_id_pairs) == want


def test_links_model_carries_the_tool_bodies() -> None:
    robot = load_robot("ur5", tool="gripper_210mm")
    mj = build_mujoco_model(robot, n_obstacles=1, geometry="links")
    tool_geoms = [n for n in mj.robot_geom_names if n.startswith("tool_")]
    assert len(tool_geoms) == len(robot.tool.bodies) > 0
    flange_body = mj.model.geom_bodyid[mj.model.geom(tool_geoms[0]).id]
    assert mj.model.body(flange_body).name == "wrist_3_link"


def test_unknown_geometry_is_refused() -> None:
    with pytest.raises(InputError, match="regions, links"):
        build_mujoco_model(load_robot("ur5"), n_obstacles=1, geometry="mesh")


def test_obstacle_slots_write_the_rows_in_use_and_park_the_rest_on_change() -> None:
    mj = build_mujoco_model(load_robot("iiwa14"), n_obstacles=3)
    data = mujoco.MjData(mj.model)
    slots = ObstacleSlots(mj, data)
    park = np.array([OBSTACLE_PARK_M, 0.0, 0.0])
    np.testing.assert_array_equal(data.mocap_pos, np.tile(park, (3, 1)))
    p3 = np.array([[0.1, 0.2, 0.3], [0.4, 0.5, 0.6], [0.7, 0.8, 0.9]])
    slots.write(p3, np.array([0.01, 0.02, 0.03]))
    np.testing.assert_array_equal(data.mocap_pos[mj.obstacle_mocap_ids], p3)
    np.testing.assert_array_equal(mj.model.geom_size[mj.obstacle_geom_ids, 0], [0.01, 0.02, 0.03])
    slots.write(p3[:1] + 1.0, np.array([0.05]))  # fewer: the two others are parked
    np.testing.assert_array_equal(data.mocap_pos[mj.obstacle_mocap_ids[0]], p3[0] + 1.0)
    np.testing.assert_array_equal(data.mocap_pos[mj.obstacle_mocap_ids[1:]], np.tile(park, (2, 1)))
    assert mj.model.geom_size[mj.obstacle_geom_ids[0], 0] == 0.05
    data.mocap_pos[mj.obstacle_mocap_ids[2]] = (1.0, 1.0, 1.0)  # nobody else writes the slots:
    slots.write(p3[:1], np.array([0.05]))  # same count, the parked rows are left alone
    np.testing.assert_array_equal(data.mocap_pos[mj.obstacle_mocap_ids[2]], (1.0, 1.0, 1.0))
    with pytest.raises(InputError, match="3 slots"):
        slots.write(np.zeros((4, 3)), np.zeros(4))
    with pytest.raises(InputError, match=r"\(P, 3\)"):
        slots.write(np.zeros((2, 2)), np.zeros(2))

"""RobotModel: pinocchio kinematics of one arm, its tool and its safety regions.

One :meth:`RobotModel.update` per control tick runs the forward pass and the joint
Jacobians once; every query afterwards (tool pose, tool Jacobian, region segments,
region point Jacobians) reads that one kinematic state.

Frames: the world frame is the robot's base frame (the model is re-rooted there at
load time). Jacobians are ``LOCAL_WORLD_ALIGNED``: world axes, taken at the point
they belong to, rows ``[linear; angular]``.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pinocchio as pin

from robots import kernels as _kernels
from robots.errors import InputError, RobotConfigError, join_names

TOOL = "tool"
"""Region endpoint placeholder: the tool point (the flange when no tool is selected)."""

TOOL_FRAME = "veer_tool"
"""Name of the pinocchio frame added at the tool point."""

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
_isfinite = math.isfinite

Endpoint = tuple[float, float, float] | str


@dataclass(frozen=True)
class ToolBody:
    """One primitive of a tool's physical (collision) geometry, in the flange frame.

    A flat-ended cylinder of axis ``a -> b`` and radius ``radius_m``, or a sphere of
    centre ``a`` when ``a == b``. Used to check that the tool's safety regions cover it
    (see ``docs/architecture.md``, safety regions); the controller never reads it.

    Attributes:
        name: Body name (unique per tool).
        a_m: (3,) first axis endpoint in the flange frame, m.
        b_m: (3,) second axis endpoint in the flange frame, m.
        radius_m: Radius, m (> 0).
    """

    name: str
    a_m: tuple[float, float, float]
    b_m: tuple[float, float, float]
    radius_m: float

    def __post_init__(self) -> None:
        for label in ("a_m", "b_m"):
            point = tuple(float(x) for x in getattr(self, label))
            if len(point) != 3 or not all(math.isfinite(x) for x in point):
                raise InputError(f"tool body {self.name!r}: {label} must be 3 finite numbers")
            object.__setattr__(self, label, point)
        radius = float(self.radius_m)
        if not math.isfinite(radius) or radius <= 0.0:
            raise InputError(f"tool body {self.name!r}: radius_m must be finite and > 0")
        object.__setattr__(self, "radius_m", radius)

    @property
    def is_sphere(self) -> bool:
        """True when both endpoints are the same point."""
        return self.a_m == self.b_m


@dataclass(frozen=True)
class ToolSpec:
    """A tool rigidly mounted on the flange.

    Attributes:
        name: Tool name, as selected in :func:`robots.load_robot`.
        T_flange_tool: (4, 4) pose of the tool point in the flange frame, m.
        description: Free text.
        bodies: The tool's physical geometry, in the flange frame (may be empty).
        region_names: Names of the safety regions the tool brings (appended after the
            robot's own regions, in the flange frame; the last one reaches the tool point).
    """

    name: str
    T_flange_tool: np.ndarray = field(repr=False)
    description: str = ""
    bodies: tuple[ToolBody, ...] = ()
    region_names: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        T = np.array(self.T_flange_tool, dtype=float)
        if T.shape != (4, 4) or not np.isfinite(T).all():
            raise InputError(f"T_flange_tool of tool {self.name!r} must be a finite (4, 4) array")
        R = T[:3, :3]
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-9) or not np.allclose(
            T[3], [0.0, 0.0, 0.0, 1.0]
        ):
            raise InputError(f"T_flange_tool of tool {self.name!r} must be a rigid transform")
        T.setflags(write=False)
        object.__setattr__(self, "T_flange_tool", T)


@dataclass(frozen=True)
class RegionSpec:
    """A safety region: a capsule of axis ``a -> b`` and radius ``radius_m`` (a sphere if a == b).

    Both endpoints are given in the local frame of ONE frame of the robot (usually a
    link), so every point of the axis moves rigidly with that link and its Jacobian
    is the linear interpolation of the endpoints' Jacobians.

    Attributes:
        name: Region name (unique per robot).
        frame: URDF link (or other frame) the endpoints are expressed in.
        a_m: (3,) first axis endpoint in ``frame``, m, or :data:`TOOL` (the tool point).
        b_m: (3,) second axis endpoint in ``frame``, m, or :data:`TOOL`.
        radius_m: Capsule radius, m (>= 0).
    """

    name: str
    frame: str
    a_m: Endpoint
    b_m: Endpoint
    radius_m: float

    def __post_init__(self) -> None:
        for label in ("a_m", "b_m"):
            value = getattr(self, label)
            if isinstance(value, str):
                if value != TOOL:
                    raise InputError(
                        f"region {self.name!r}: {label} must be 3 numbers or {TOOL!r}, "
                        f"got {value!r}"
                    )
                continue
            point = tuple(float(x) for x in value)
            if len(point) != 3 or not all(math.isfinite(x) for x in point):
                raise InputError(f"region {self.name!r}: {label} must be 3 finite numbers")
            object.__setattr__(self, label, point)
        radius = float(self.radius_m)
        if not math.isfinite(radius) or radius < 0.0:
            raise InputError(f"region {self.name!r}: radius_m must be finite and >= 0")
        object.__setattr__(self, "radius_m", radius)

    @property
    def is_sphere(self) -> bool:
        """True when both endpoints are the same point."""
        return self.a_m == self.b_m


def _readonly(values: np.ndarray) -> np.ndarray:
    values.setflags(write=False)
    return values


def _frame_translations_view(data: pin.Data, n_frames: int) -> np.ndarray | None:
    """A live (n_frames, 3) read-only view of every ``data.oMf[i].translation``, or None.

    ``data.oMf`` is a contiguous std::vector of SE3; the view is only returned when the
    address of every frame's translation matches a constant stride, so it is exact.
    """
    views = [data.oMf[i].translation for i in range(n_frames)]
    first = views[0]
    if first.strides != (8,) or first.dtype != np.float64:
        return None
    addresses = [v.__array_interface__["data"][0] for v in views]
    stride = addresses[1] - addresses[0] if n_frames > 1 else 0
    if any(address != addresses[0] + i * stride for i, address in enumerate(addresses)):
        return None
    if any(v.strides != (8,) for v in views):
        return None
    return np.lib.stride_tricks.as_strided(
        first, shape=(n_frames, 3), strides=(stride, 8), writeable=False
    )


class RegionDistanceInputs(NamedTuple):
    """What ``tasks.geometry.frame_region_distances`` reads of the robot.

    Attributes:
        frames_m: (F, 3) live view of every frame's world position, m.
        ids_a, ids_b: (K,) int64 frame rows of each region's axis start and end.
        region_radius_m: (K,) region radii, m (a writable copy).
        spheres: Every region is a sphere.
    """

    frames_m: np.ndarray
    ids_a: np.ndarray
    ids_b: np.ndarray
    region_radius_m: np.ndarray
    spheres: bool


class PointJacobianInputs(NamedTuple):
    """What the region point-Jacobian kernel reads besides the positions (read-only).

    Attributes:
        J_world: (6, n) pinocchio's joint Jacobians ``data.J`` (world axes, [v; ω] columns),
            a live view.
        frame_ids: (E,) int64 row of each axis endpoint in the positions array.
        support: (E, n) 1.0 where joint j moves endpoint e, else 0.0.
        ia, ib: (K,) int64 endpoint index of each region's axis start and end.
    """

    J_world: np.ndarray
    frame_ids: np.ndarray
    support: np.ndarray
    ia: np.ndarray
    ib: np.ndarray


class RobotModel:
    """Kinematics of one arm (pinocchio), with its tool frame and its safety regions.

    Build it with :func:`robots.load_robot`; the constructor is for robots assembled in
    code. The model starts at ``q_home_rad`` (already updated).

    Attributes:
        name: Robot name.
        nq: Number of joints n (every joint is 1-DOF, so nq == nv).
        joint_names: (n,) joint names in configuration order.
        q_min_rad, q_max_rad: (n,) joint position limits, rad (m for prismatic joints).
        dq_max_rad_s: (n,) joint speed limits, rad/s.
        ddq_max_rad_s2: (n,) joint acceleration limits, rad/s².
        q_home_rad: (n,) home configuration, rad.
        region_names: (K,) region names.
        region_frames: (K,) frame (link) each region's endpoints are given in.
        region_radius_m: (K,) region radii, m.
        base_frame, flange_frame: Frame names of the base (= world) and of the flange.
        tool: The selected tool, or None (tool point = flange).
        tool_names: Tools this robot declares (selectable at load time).
        urdf_path: The URDF file, when the model came from one.

    All arrays are read-only. ``model`` and ``data`` are the pinocchio objects (do not
    replace them; ``data`` is overwritten by every :meth:`update`).
    """

    def __init__(
        self,
        model: pin.Model,
        *,
        name: str,
        base_frame: str,
        flange_frame: str,
        regions: Sequence[RegionSpec],
        ddq_max_rad_s2: np.ndarray,
        q_min_rad: np.ndarray | None = None,
        q_max_rad: np.ndarray | None = None,
        dq_max_rad_s: np.ndarray | None = None,
        q_home_rad: np.ndarray | None = None,
        tool: ToolSpec | None = None,
        tool_names: Sequence[str] = (),
        urdf_path: Path | None = None,
        source: Path | None = None,
    ) -> None:
        """Wrap a pinocchio model (copied) and add the tool and region frames.

        Args:
            model: Pinocchio model, 1-DOF joints only (revolute or prismatic).
            name: Robot name.
            base_frame: Frame fixed to the model root; becomes the world frame.
            flange_frame: Frame of the mounting flange.
            regions: Safety regions (see :class:`RegionSpec`).
            ddq_max_rad_s2: (n,) acceleration limits, rad/s² (> 0).
            q_min_rad, q_max_rad: (n,) position limits; None = the model's.
            dq_max_rad_s: (n,) speed limits, rad/s (> 0); None = the model's.
            q_home_rad: (n,) home pose inside the limits; None = zeros clipped to the limits.
            tool: Tool on the flange, or None.
            tool_names: Names of the tools the robot declares (for reporting).
            urdf_path: URDF file the model was built from, if any.
            source: File the configuration came from (named in error messages).

        Raises:
            RobotConfigError: A frame, joint, limit or region that does not fit the model.
        """
        self._source = source
        self.name = name
        model = pin.Model(model)
        self._check_joints(model)
        n = model.nq
        self.nq = n
        self.joint_names = tuple(list(model.names)[1:])
        self.tool = tool
        self.tool_names = tuple(tool_names)
        self.urdf_path = urdf_path

        frame_names = [f.name for f in model.frames]
        self.base_frame = base_frame
        self.flange_frame = flange_frame
        self._reroot(model, self._find_frame(model, base_frame, "base_frame", frame_names))
        flange_id = self._find_frame(model, flange_frame, "flange_frame", frame_names)
        if TOOL_FRAME in frame_names:
            raise self._error(
                f"frame name {TOOL_FRAME!r} is reserved for the tool point; rename it in the URDF",
                field="urdf",
                value=TOOL_FRAME,
            )

        flange = model.frames[flange_id]
        T_flange_tool = pin.SE3.Identity() if tool is None else pin.SE3(tool.T_flange_tool)
        self._tool_id = model.addFrame(
            pin.Frame(
                TOOL_FRAME,
                flange.parentJoint,
                flange_id,
                flange.placement * T_flange_tool,
                pin.FrameType.OP_FRAME,
            )
        )

        self._build_regions(model, regions, frame_names)
        self._set_limits(model, q_min_rad, q_max_rad, dq_max_rad_s, ddq_max_rad_s2, q_home_rad)

        self._model = model
        self._data = model.createData()
        self._frame_ids = {f.name: i for i, f in enumerate(model.frames)}
        self._q_shape = (n,)
        self._oMf_tool = self._data.oMf[self._tool_id]
        n_frames = model.nframes
        self._all_translations = _frame_translations_view(self._data, n_frames)
        self._endpoint_translations = [self._data.oMf[i].translation for i in self._endpoint_ids]
        # data.J is a view of pinocchio's (6, n) joint Jacobian; its memory lives as long as
        # the data, so one view serves every tick.
        self._J_world = self._data.J
        self._segments: tuple[np.ndarray, np.ndarray] | None = None
        self._tool_jacobian: np.ndarray | None = None
        self.update(self.q_home_rad)
        if self._all_translations is not None:
            fast = self._all_translations[self._endpoint_ids_arr]
            slow = np.array(self._endpoint_translations).reshape(-1, 3)
            if not np.array_equal(fast, slow):
                self._all_translations = None
                self._segments = None
        # Region point Jacobians (robots.kernels): endpoint positions are read straight from
        # the frame placements (the live view) or, without it, gathered per call.
        if self._all_translations is not None:
            self._kernel_frame_ids = self._endpoint_ids_arr.astype(np.int64)
            # A writable twin of the read-only view, for the kernel only (numba types a
            # read-only argument in Python, ~1 µs per call); the kernel only reads it.
            view = self._all_translations
            self._kernel_all_translations = np.lib.stride_tricks.as_strided(
                self._data.oMf[0].translation, shape=view.shape, strides=view.strides
            )
        else:
            self._kernel_frame_ids = np.arange(len(self._endpoint_ids), dtype=np.int64)
        _kernels.warmup_all()

    def __repr__(self) -> str:
        tool = None if self.tool is None else self.tool.name
        return (
            f"RobotModel(name={self.name!r}, nq={self.nq}, tool={tool!r}, "
            f"regions={len(self.region_names)})"
        )

    # ------------------------------------------------------------------ construction

    def _error(self, message: str, **kwargs: object) -> RobotConfigError:
        return RobotConfigError(message, source=self._source, **kwargs)  # type: ignore[arg-type]

    def _check_joints(self, model: pin.Model) -> None:
        bad = [
            model.names[j]
            for j in range(1, model.njoints)
            if model.joints[j].nq != 1 or model.joints[j].nv != 1
        ]
        if bad or model.njoints < 2:
            raise self._error(
                "every joint must be 1-DOF (revolute with limits, or prismatic); "
                f"not supported: {join_names(bad) if bad else 'a model without joints'} "
                "(continuous joints: declare them revolute with limits)",
                field="urdf",
                value=tuple(bad),
            )

    def _find_frame(
        self, model: pin.Model, name: str, field_name: str, frame_names: list[str]
    ) -> int:
        if not isinstance(name, str) or name not in frame_names:
            raise self._error(
                f"{field_name}: unknown frame {name!r}; valid frames are "
                f"{join_names(sorted(frame_names))}",
                field=field_name,
                value=name,
                valid=sorted(frame_names),
            )
        return model.getFrameId(name)

    def _reroot(self, model: pin.Model, base_id: int) -> None:
        """Express the whole model in the base frame (the base frame becomes the world)."""
        base = model.frames[base_id]
        if base.parentJoint != 0:
            fixed = sorted(f.name for f in model.frames if f.parentJoint == 0)
            raise self._error(
                f"base_frame {base.name!r} moves with joint {model.names[base.parentJoint]!r}; "
                f"it must be fixed to the model root: valid frames are {join_names(fixed)}",
                field="base_frame",
                value=base.name,
                valid=fixed,
            )
        T_root_base = pin.SE3(base.placement)
        if T_root_base.isIdentity():
            return
        T_base_root = T_root_base.inverse()
        for j in range(1, model.njoints):
            if model.parents[j] == 0:
                model.jointPlacements[j] = T_base_root * model.jointPlacements[j]
        for i in range(model.nframes):
            if model.frames[i].parentJoint == 0:
                model.frames[i].placement = T_base_root * model.frames[i].placement

    def _build_regions(
        self, model: pin.Model, regions: Sequence[RegionSpec], frame_names: list[str]
    ) -> None:
        names = [r.name for r in regions]
        duplicates = sorted({x for x in names if names.count(x) > 1})
        if duplicates:
            raise self._error(
                f"region names must be unique; repeated: {join_names(duplicates)}",
                field="regions",
                value=tuple(duplicates),
            )
        tool_joint = model.frames[self._tool_id].parentJoint
        endpoint_ids: list[int] = []
        ia: list[int] = []
        ib: list[int] = []

        def endpoint(region_index: int, spec: RegionSpec, frame_id: int, value: Endpoint) -> int:
            if value == TOOL:
                frame_joint = model.frames[frame_id].parentJoint
                if frame_joint != tool_joint:
                    raise self._error(
                        f"regions[{region_index}] ({spec.name!r}): endpoint {TOOL!r} rides on "
                        f"joint {model.names[tool_joint]!r} but frame {spec.frame!r} rides on "
                        f"joint {model.names[frame_joint]!r}; give the region in a frame of "
                        "the flange's link",
                        field=f"regions[{region_index}].frame",
                        value=spec.frame,
                    )
                fid = self._tool_id
            else:
                parent = model.frames[frame_id]
                placement = parent.placement * pin.SE3(np.eye(3), np.array(value, dtype=float))
                fid = model.addFrame(
                    pin.Frame(
                        f"veer_region_{spec.name}_{len(endpoint_ids)}",
                        parent.parentJoint,
                        frame_id,
                        placement,
                        pin.FrameType.OP_FRAME,
                    )
                )
            endpoint_ids.append(fid)
            return len(endpoint_ids) - 1

        for i, spec in enumerate(regions):
            if spec.frame not in frame_names:
                raise self._error(
                    f"regions[{i}] ({spec.name!r}): unknown frame {spec.frame!r}; "
                    f"valid frames are {join_names(sorted(frame_names))}",
                    field=f"regions[{i}].frame",
                    value=spec.frame,
                    valid=sorted(frame_names),
                )
            frame_id = model.getFrameId(spec.frame)
            a = endpoint(i, spec, frame_id, spec.a_m)
            ia.append(a)
            ib.append(a if spec.is_sphere else endpoint(i, spec, frame_id, spec.b_m))

        self.region_names = tuple(names)
        self.region_frames = tuple(r.frame for r in regions)
        self.region_radius_m = _readonly(np.array([r.radius_m for r in regions], dtype=float))
        self._endpoint_ids = endpoint_ids
        self._endpoint_ids_arr = np.array(endpoint_ids, dtype=np.intp)
        self._ia = np.array(ia, dtype=np.intp)
        self._ib = np.array(ib, dtype=np.intp)
        self._ia_list = ia
        self._ib_list = ib
        self._seg_ids_a = self._endpoint_ids_arr[self._ia] if ia else self._ia
        self._seg_ids_b = self._endpoint_ids_arr[self._ib] if ib else self._ib
        self._all_spheres = ia == ib
        self._n_regions = len(ia)
        # (E, 1, n): 1 where joint column i moves endpoint e (the joints supporting its link)
        support = np.zeros((len(endpoint_ids), 1, model.nv))
        for e, fid in enumerate(endpoint_ids):
            for joint in model.supports[model.frames[fid].parentJoint]:
                if joint > 0:
                    support[e, 0, model.idx_vs[joint]] = 1.0
        self._endpoint_support = np.ascontiguousarray(support[:, 0, :])
        self._ia64 = self._ia.astype(np.int64)
        self._ib64 = self._ib.astype(np.int64)

    def _vector(
        self, values: np.ndarray | None, default: np.ndarray, field_name: str
    ) -> np.ndarray:
        out = np.array(default if values is None else values, dtype=float)
        if out.shape != (self.nq,):
            raise self._error(
                f"{field_name} must have shape ({self.nq},) (one per joint: "
                f"{join_names(self.joint_names)}), got {out.shape}",
                field=field_name,
                value=out.shape,
            )
        return out

    def _set_limits(
        self,
        model: pin.Model,
        q_min_rad: np.ndarray | None,
        q_max_rad: np.ndarray | None,
        dq_max_rad_s: np.ndarray | None,
        ddq_max_rad_s2: np.ndarray,
        q_home_rad: np.ndarray | None,
    ) -> None:
        q_min = self._vector(q_min_rad, model.lowerPositionLimit, "q_min_rad")
        q_max = self._vector(q_max_rad, model.upperPositionLimit, "q_max_rad")
        dq_max = self._vector(dq_max_rad_s, model.velocityLimit, "dq_max_rad_s")
        ddq_max = self._vector(ddq_max_rad_s2, np.zeros(self.nq), "ddq_max_rad_s2")
        bad = [
            self.joint_names[j]
            for j in range(self.nq)
            if not (np.isfinite(q_min[j]) and np.isfinite(q_max[j]) and q_min[j] < q_max[j])
        ]
        if bad:
            raise self._error(
                "position limits must be finite with q_min < q_max; "
                f"check joints {join_names(bad)}",
                field="q_min_rad",
                value=tuple(bad),
                valid=self.joint_names,
            )
        for label, values in (("dq_max_rad_s", dq_max), ("ddq_max_rad_s2", ddq_max)):
            bad = [
                self.joint_names[j]
                for j in range(self.nq)
                if not (np.isfinite(values[j]) and values[j] > 0.0)
            ]
            if bad:
                raise self._error(
                    f"{label}: limits must be finite and > 0 (missing from the URDF and "
                    f"robot.toml?); check joints {join_names(bad)}",
                    field=label,
                    value=tuple(bad),
                    valid=self.joint_names,
                )
        q_home = self._vector(q_home_rad, np.clip(np.zeros(self.nq), q_min, q_max), "q_home_rad")
        outside = [
            self.joint_names[j] for j in range(self.nq) if not (q_min[j] <= q_home[j] <= q_max[j])
        ]
        if outside:
            raise self._error(
                f"q_home is outside the position limits at joints {join_names(outside)}",
                field="q_home_rad",
                value=tuple(outside),
                valid=self.joint_names,
            )
        model.lowerPositionLimit = q_min
        model.upperPositionLimit = q_max
        model.velocityLimit = dq_max
        self.q_min_rad = _readonly(q_min)
        self.q_max_rad = _readonly(q_max)
        self.dq_max_rad_s = _readonly(dq_max)
        self.ddq_max_rad_s2 = _readonly(ddq_max)
        self.q_home_rad = _readonly(q_home)

    # ------------------------------------------------------------------ state

    @property
    def model(self) -> pin.Model:
        """The pinocchio model (with the tool and region frames)."""
        return self._model

    @property
    def data(self) -> pin.Data:
        """The pinocchio data of the last :meth:`update`."""
        return self._data

    @property
    def tool_frame(self) -> str:
        """Name of the pinocchio frame at the tool point (the flange when no tool)."""
        return TOOL_FRAME

    def update(self, q: np.ndarray) -> None:
        """Run the kinematics at ``q``: joint placements, joint Jacobians, frame placements.

        Call once per tick; every other query reads this state.

        Args:
            q: (n,) joint positions, rad, finite.

        Raises:
            InputError: ``q`` has the wrong shape or is not finite.
        """
        if type(q) is not np.ndarray or q.dtype != np.float64:
            q = np.asarray(q, dtype=np.float64)
        if q.shape != self._q_shape:
            raise InputError(f"q must have shape ({self.nq},), got {q.shape}")
        if not all(map(_isfinite, q.tolist())):
            raise InputError(f"q must be finite, got {q}")
        pin.computeJointJacobians(self._model, self._data, q)
        pin.updateFramePlacements(self._model, self._data)
        self._segments = None
        self._tool_jacobian = None

    # ------------------------------------------------------------------ tool

    def T_world_tool(self) -> np.ndarray:
        """(4, 4) pose of the tool point in the world (base) frame, m."""
        return self._oMf_tool.homogeneous

    def tool_jacobian(self) -> np.ndarray:
        """(6, n) Jacobian of the tool point, world axes, rows [linear (m/s); angular (rad/s)].

        Cached until the next :meth:`update`; the array is read-only.
        """
        J = self._tool_jacobian
        if J is None:
            J = pin.getFrameJacobian(self._model, self._data, self._tool_id, _LWA)
            J.setflags(write=False)
            self._tool_jacobian = J
        return J

    # ------------------------------------------------------------------ any frame

    def _frame_id(self, frame_name: str) -> int:
        fid = self._frame_ids.get(frame_name)
        if fid is None:
            valid = sorted(self._frame_ids)
            raise RobotConfigError(
                f"unknown frame {frame_name!r} on robot {self.name!r}; valid frames are "
                f"{join_names(valid)}",
                field="frame_name",
                value=frame_name,
                valid=valid,
            )
        return fid

    def T_world_frame(self, frame_name: str) -> np.ndarray:
        """(4, 4) pose of a frame in the world (base) frame, m."""
        return self._data.oMf[self._frame_id(frame_name)].homogeneous

    def frame_jacobian(self, frame_name: str) -> np.ndarray:
        """(6, n) Jacobian of a frame's origin, world axes, rows [linear; angular]."""
        return pin.getFrameJacobian(self._model, self._data, self._frame_id(frame_name), _LWA)

    def point_jacobian(self, frame_name: str, p_world_m: np.ndarray) -> np.ndarray:
        """(3, n) linear Jacobian of a point rigidly attached to a frame's link, world axes.

        ``J_p = J_v − skew(p − o) J_ω`` with ``J`` the frame's world-aligned Jacobian and
        ``o`` its origin.

        Args:
            frame_name: Frame whose link carries the point.
            p_world_m: (3,) current position of the point in the world frame, m.
        """
        fid = self._frame_id(frame_name)
        p = np.asarray(p_world_m, dtype=float)
        if p.shape != (3,) or not np.isfinite(p).all():
            raise InputError(f"p_world_m must be a finite (3,) array, got {p_world_m!r}")
        J = pin.getFrameJacobian(self._model, self._data, fid, _LWA)
        dx, dy, dz = p - self._data.oMf[fid].translation
        skew = np.array([[0.0, -dz, dy], [dz, 0.0, -dx], [-dy, dx, 0.0]])
        return J[:3] - skew @ J[3:]

    # ------------------------------------------------------------------ regions

    def region_segments(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis endpoints of every region in the world frame.

        Returns:
            ``(a, b)``, each (K, 3), m; ``a[k] == b[k]`` for a sphere. Read-only arrays,
            cached until the next :meth:`update`.
        """
        segments = self._segments
        if segments is None:
            everything = self._all_translations
            if everything is not None:
                a = everything.take(self._seg_ids_a, axis=0)
                b = a if self._all_spheres else everything.take(self._seg_ids_b, axis=0)
            else:
                points = self._endpoint_positions()
                a = points.take(self._ia, axis=0)
                b = a if self._all_spheres else points.take(self._ib, axis=0)
            a.setflags(write=False)
            b.setflags(write=False)
            segments = self._segments = (a, b)
        return segments

    def _endpoint_positions(self) -> np.ndarray:
        """(E, 3) world positions of every endpoint frame, m."""
        if self._all_translations is not None:
            return self._all_translations.take(self._endpoint_ids_arr, axis=0)
        return np.array(self._endpoint_translations).reshape(-1, 3)

    def region_distance_inputs(self) -> RegionDistanceInputs | None:
        """The arguments of ``tasks.geometry.frame_region_distances`` besides the
        obstacles, or None when the robot has no live view of its frame placements (then use
        :meth:`region_segments`). The frames view is live: valid after every update."""
        if self._all_translations is None:
            return None
        return RegionDistanceInputs(
            self._kernel_all_translations,
            np.ascontiguousarray(self._seg_ids_a, dtype=np.int64),
            np.ascontiguousarray(self._seg_ids_b, dtype=np.int64),
            np.array(self.region_radius_m),
            bool(self._all_spheres),
        )

    def point_jacobian_inputs(self) -> PointJacobianInputs:
        """The fixed arrays of the region point-Jacobian kernel (``robots.kernels``), for
        compiled callers that fuse it into their own kernels (the safety filter).

        ``J_world`` is a live view of pinocchio's joint Jacobians: valid after every
        :meth:`update` without calling this again. The positions the frame ids index change
        with every update: :meth:`point_jacobian_positions`.
        """
        return PointJacobianInputs(
            self._J_world, self._kernel_frame_ids, self._endpoint_support, self._ia64, self._ib64
        )

    def point_jacobian_positions(self) -> np.ndarray:
        """(F, 3) world positions, m, that :meth:`point_jacobian_inputs`' ``frame_ids`` index
        (a live view, or a gathered copy when the robot has none), as of the last update."""
        return self._kernel_positions()

    def _kernel_positions(self) -> np.ndarray:
        """Positions the Jacobian kernel indexes with ``_kernel_frame_ids``: (F, 3) or (E, 3)."""
        if self._all_translations is not None:
            return self._kernel_all_translations
        return self._endpoint_positions()

    def _point_jacobians(self, k: np.ndarray, t: np.ndarray, batched: bool) -> np.ndarray:
        """(P, 3, n) axis point Jacobians from ``data.J`` (robots.kernels); k int64, t float64."""
        out = np.empty((k.shape[0], 3, self.nq))
        code = _kernels.kernels().point_jacobians(
            self._J_world,
            self._kernel_positions(),
            self._kernel_frame_ids,
            self._endpoint_support,
            self._ia64,
            self._ib64,
            k,
            t,
            batched,
            out,
        )
        if code == 1:
            raise InputError(
                f"k must be in [0, {self._n_regions}), got values {k.min()}..{k.max()}"
            )
        if code == 2:
            raise InputError("t must be finite and in [0, 1]")
        return out

    def region_point_jacobian(self, k: int, t: float) -> np.ndarray:
        """(3, n) linear Jacobian of the axis point ``a_k + t (b_k − a_k)``, world axes.

        Exact for a rigid link: ``(1 − t) J_a + t J_b``, with ``J_a``, ``J_b`` the
        endpoints' Jacobians (``J_p = J_v − skew(p) J_ω`` of ``data.J`` on the joints that
        carry the link).

        Args:
            k: Region index in [0, K).
            t: Position along the axis in [0, 1] (no effect for a sphere).
        """
        k = operator.index(k)
        if not 0 <= k < self._n_regions:
            raise InputError(f"k must be in [0, {self._n_regions}), got {k}")
        t = float(t)
        if not 0.0 <= t <= 1.0:
            raise InputError(f"t must be in [0, 1], got {t}")
        return self._point_jacobians(np.array([k], np.int64), np.array([t]), False)[0]

    def region_point_jacobians(self, k: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Batched :meth:`region_point_jacobian`.

        Args:
            k: (P,) region indices in [0, K).
            t: (P,) positions along the axes in [0, 1].

        Returns:
            (P, 3, n) linear Jacobians, world axes (``J_a + t (J_b − J_a)``).
        """
        k = np.asarray(k)
        t = np.asarray(t, dtype=np.float64)
        if k.ndim != 1 or t.shape != k.shape:
            raise InputError(f"k and t must be 1-D of equal length, got {k.shape} and {t.shape}")
        if k.size == 0:
            return np.zeros((0, 3, self.nq))
        if k.dtype.kind not in "iu":
            raise InputError(f"k must hold integers, got dtype {k.dtype}")
        if k.dtype != np.int64 or not k.flags.c_contiguous:
            k = np.ascontiguousarray(k, dtype=np.int64)
        if not t.flags.c_contiguous:
            t = np.ascontiguousarray(t)
        return self._point_jacobians(k, t, True)

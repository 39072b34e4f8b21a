"""The shipped scenarios, read as TOML files without importing the controller package.

The web process may import only :mod:`transport` and :mod:`robots`, so the scenario list is
taken from the TOML files under ``controller/sim/scenarios/`` (located with
:func:`importlib.util.find_spec`, which imports nothing) and their ``robot`` and
``start.q_deg`` keys.
"""

from __future__ import annotations

import importlib.util
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

from robots.errors import VeerError


class ScenarioFileError(VeerError, ValueError):
    """A scenario TOML file the web UI cannot use.

    Attributes:
        field: The offending key (``"robot"``, ``"start.q_deg"``).
        value: Its value.
    """

    def __init__(self, path: Path, field: str, value: object, valid: str) -> None:
        self.field = field
        self.value = value
        super().__init__(f"{path}: invalid {field}={value!r}: expected {valid}")


@dataclass(frozen=True)
class ScenarioInfo:
    """What the page needs of one scenario.

    Attributes:
        name: Scenario name (the file's ``name`` key, else its stem).
        robot: Robot name (``"ur5"``, ``"iiwa14"``).
        q_start_rad: Start pose, (n,) rad, or None when the file gives none.
        path: The TOML file.
    """

    name: str
    robot: str
    q_start_rad: tuple[float, ...] | None
    path: Path


def scenarios_dir() -> Path | None:
    """``controller/sim/scenarios`` of the installed controller package, or None."""
    try:
        spec = importlib.util.find_spec("controller")
    except (ImportError, ValueError):
        return None
    if spec is None or not spec.submodule_search_locations:
        return None
    for location in spec.submodule_search_locations:
        candidate = Path(location) / "sim" / "scenarios"
        if candidate.is_dir():
            return candidate
    return None


def read_scenario(path: Path) -> ScenarioInfo:
    """The name, robot and start pose of one scenario file.

    Raises:
        ScenarioFileError: Not TOML, no string ``robot``, or a ``start.q_deg`` that is not a
            list of finite numbers.
    """
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as e:
        raise ScenarioFileError(path, "payload", str(e), "a TOML file") from None
    robot = data.get("robot")
    if not isinstance(robot, str) or not robot:
        raise ScenarioFileError(path, "robot", robot, "a robot name such as 'ur5'")
    name = data.get("name", path.stem)
    if not isinstance(name, str) or not name:
        raise ScenarioFileError(path, "name", name, "a non-empty string")
    start = data.get("start", {})
    q_deg = start.get("q_deg") if isinstance(start, dict) else None
    q: tuple[float, ...] | None = None
    if q_deg is not None:
        ok = isinstance(q_deg, list) and all(
            isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
            for v in q_deg
        )
        if not ok:
            raise ScenarioFileError(path, "start.q_deg", q_deg, "a list of finite numbers (deg)")
        q = tuple(math.radians(v) for v in q_deg)
    return ScenarioInfo(name=name, robot=robot, q_start_rad=q, path=path)


def scenarios_for(robot: str, directory: Path | None = None) -> dict[str, ScenarioInfo]:
    """Every shipped scenario of ``robot``, by name, sorted by name.

    Args:
        robot: Robot name as in the scenario files' ``robot`` key.
        directory: Where to look; None = :func:`scenarios_dir`.

    Returns:
        An empty dict when no scenario directory is found. Files that cannot be read are
        skipped (the controller reports them when asked to load one).
    """
    directory = scenarios_dir() if directory is None else directory
    if directory is None:
        return {}
    found: dict[str, ScenarioInfo] = {}
    for path in sorted(directory.glob("*.toml")):
        try:
            info = read_scenario(path)
        except (ScenarioFileError, OSError):
            continue
        if info.robot == robot:
            found[info.name] = info
    return dict(sorted(found.items()))

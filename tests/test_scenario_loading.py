"""Scenario files: every shipped one loads; bad content names the field and what it accepts."""

from __future__ import annotations

import tomllib
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

from controller.errors import ConfigError
from controller.params import MODES
from controller.sim.run import run_scenario
from controller.sim.scenario import (
    Scenario,
    load_scenario,
    scenario_from_dict,
    scenario_names,
)

MINIMAL = """
name = "tiny"
robot = "ur5"
duration_s = 0.1
[start]
q_deg = [0, -90, 90, -90, -90, 0]
[goal]
offset_m = [0.0, 0.01, 0.0]
"""


def _minimal() -> dict:
    return tomllib.loads(MINIMAL)


def _error(data: dict) -> ConfigError:
    with pytest.raises(ConfigError) as info:
        scenario_from_dict(data)
    return info.value


@pytest.mark.parametrize("name", scenario_names())
def test_every_shipped_scenario_loads(name: str) -> None:
    sc = load_scenario(name)
    assert isinstance(sc, Scenario)
    assert sc.name == name  # the file name is the scenario's name
    assert sc.robot in ("ur5", "iiwa14")
    assert sc.mode in MODES
    assert sc.duration_s > 0 and 0 < sc.dt_s <= 0.01
    n = 6 if sc.robot == "ur5" else 7
    assert sc.q_start_rad.shape == (n,)
    assert (sc.goal_position_m is None) != (sc.goal_offset_m is None)
    assert sc.source == f"shipped:{name}"


def test_shipped_names_are_the_toml_files() -> None:
    root = resources.files("controller.sim.scenarios")
    files = sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".toml"))
    assert list(scenario_names()) == files
    assert len(files) >= 9


def test_minimal_scenario_takes_the_documented_defaults() -> None:
    sc = scenario_from_dict(_minimal())
    assert sc.mode == "full" and sc.law == "dls" and sc.solver is None and sc.tool is None
    assert sc.dt_s == 0.002
    assert sc.v_max_m_s == 0.1 and sc.a_max_m_s2 == 0.5 and sc.t_hold_s == 0.0
    np.testing.assert_allclose(np.degrees(sc.q_start_rad), [0, -90, 90, -90, -90, 0])
    np.testing.assert_array_equal(sc.goal_offset_m, [0.0, 0.01, 0.0])
    assert sc.static_obstacles == () and sc.obstacles == ()


def test_unknown_top_level_key_is_named_with_the_valid_ones() -> None:
    data = _minimal() | {"durations": 3.0}
    err = _error(data)
    assert err.field == "durations"
    assert "duration_s" in err.valid and "gains" in err.valid
    assert "durations" in str(err)


def test_bad_mode_lists_the_modes() -> None:
    err = _error(_minimal() | {"mode": "sideways"})
    assert err.field == "mode"
    assert err.value == "sideways"
    assert all(mode in err.valid for mode in MODES)


def test_missing_duration_is_named() -> None:
    data = _minimal()
    del data["duration_s"]
    err = _error(data)
    assert err.field == "duration_s"
    assert "required" in err.valid


@pytest.mark.parametrize("bad", [0.0, -1.0, "5", True])
def test_non_positive_or_non_numeric_duration_is_refused(bad) -> None:
    err = _error(_minimal() | {"duration_s": bad})
    assert err.field == "duration_s"


def test_goal_with_both_position_and_offset_is_refused() -> None:
    data = _minimal()
    data["goal"] = {"position_m": [0.1, 0.2, 0.3], "offset_m": [0.0, 0.1, 0.0]}
    err = _error(data)
    assert err.field == "goal"
    assert "exactly one of position_m or offset_m" in err.valid


def test_goal_with_neither_is_refused() -> None:
    data = _minimal()
    data["goal"] = {}
    assert _error(data).field == "goal"


def test_unknown_gain_lists_the_valid_gains() -> None:
    data = _minimal() | {"gains": {"k_ee": 3.0}}
    err = _error(data)
    assert err.field == "gains.k_ee"
    for valid in ("k_e", "d_safe_m", "v_rep_m_s", "qp", "dls"):
        assert valid in err.valid


def test_unknown_nested_gain_is_named_with_its_table() -> None:
    err = _error(_minimal() | {"gains": {"qp": {"slackk": 1.0}}})
    assert err.field == "gains.qp.slackk"
    assert "slack" in err.valid


def test_known_gains_override_the_defaults() -> None:
    sc = scenario_from_dict(_minimal() | {"gains": {"k_e": 12.0, "qp": {"slack": 5.0}}})
    assert sc.params.k_e == 12.0
    assert sc.params.qp.slack == 5.0


def test_bad_obstacle_field_is_named_by_index() -> None:
    data = _minimal() | {"obstacles": [{"radius_m": 0.04, "motion": "teleport"}]}
    err = _error(data)
    assert err.field == "obstacles[0].motion"
    assert "waypoints" in err.valid


def test_wrong_start_length_is_refused_at_run_time() -> None:
    data = _minimal()
    data["start"] = {"q_deg": [0, -90, 90, -90, -90]}  # 5 angles for a 6-joint arm
    sc = scenario_from_dict(data)  # the robot is not known while loading
    with pytest.raises(ConfigError) as info:
        run_scenario(sc)
    assert info.value.field == "start.q_deg"
    assert "6 joint angles" in info.value.valid


def test_loading_from_a_path(tmp_path: Path) -> None:
    path = tmp_path / "mine.toml"
    path.write_text(MINIMAL)
    for arg in (path, str(path)):
        sc = load_scenario(arg)
        assert sc.name == "tiny"
        assert sc.source == str(path)
        want = scenario_from_dict(_minimal())
        assert (sc.robot, sc.duration_s, sc.params) == (want.robot, want.duration_s, want.params)
        np.testing.assert_array_equal(sc.q_start_rad, want.q_start_rad)
        np.testing.assert_array_equal(sc.goal_offset_m, want.goal_offset_m)


def test_unknown_name_lists_the_shipped_scenarios(tmp_path: Path) -> None:
    with pytest.raises(ConfigError) as info:
        load_scenario("paper-test99")
    assert info.value.field == "scenario"
    assert all(name in info.value.valid for name in scenario_names())
    not_toml = tmp_path / "mine.txt"
    not_toml.write_text(MINIMAL)
    with pytest.raises(ConfigError):
        load_scenario(not_toml)


def test_invalid_toml_is_a_config_error(tmp_path: Path) -> None:
    path = tmp_path / "broken.toml"
    path.write_text('name = "x"\nduration_s = = 3\n')
    with pytest.raises(ConfigError) as info:
        load_scenario(path)
    assert "valid TOML" in info.value.valid

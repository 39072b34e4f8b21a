"""Issue claims on the paper's scenarios: the QP laws against the paper's DLS laws.

``qp`` and ``hqp`` (with the default solver) spend no time inside the safety distance, never
exceed a joint limit, and track the tool no worse than ``dls`` while no obstacle is near,
compared on the ticks that are free in every run (``controller.report.compare``).
"""

from __future__ import annotations

import numpy as np
import pytest

from controller.report.compare import _add_common_free_error
from controller.sim.scenario import scenario_names

PAPER = [n for n in scenario_names() if n.startswith("paper-")]
QP_LAWS = ("qp", "hqp")


@pytest.mark.parametrize("name", PAPER)
@pytest.mark.parametrize("law", QP_LAWS)
def test_qp_laws_keep_the_safety_distance_and_the_limits(scenario_runs, name, law):
    run = scenario_runs.get(name, law)
    m = run.metrics
    assert m["time_inside_safety_s"] == 0.0
    assert m["min_distance_m"] >= m["safety_distance_m"]
    speed = np.array(m["max_joint_speed_rad_s"])
    assert np.all(speed <= np.array(m["joint_speed_limit_rad_s"]) * (1 + 1e-9))
    assert np.all(np.isfinite(run.result.dq_rad_s))
    assert m["goal_reached"]
    assert not any(e["kind"] in ("LAW_FAILURE", "NON_FINITE") for e in m["supervisor_events"])


@pytest.mark.parametrize("name", PAPER)
def test_qp_laws_track_no_worse_than_dls_when_no_obstacle_is_near(scenario_runs, name):
    runs = [scenario_runs.get(name, law) for law in ("dls", *QP_LAWS)]
    rows = [dict(r.metrics) for r in runs]
    _add_common_free_error(rows, [r.result for r in runs])
    errors = [row["ee_position_error_free_common_rms_mm"] for row in rows]
    if errors[0] is None:
        # A static obstacle is near during the whole run (fig4, test4): compare whole runs.
        errors = [row["ee_position_error_rms_mm"] for row in rows]
    dls = errors[0]
    for law, err in zip(QP_LAWS, errors[1:], strict=True):
        # Equal to the DLS law's to 1 %: the hqp posture level keeps the tracked rows to a
        # 1e-6 band, which shows in the fourth digit (0.1 µm).
        assert err <= dls * 1.01, f"{law}: {err:.5f} mm against dls {dls:.5f} mm"

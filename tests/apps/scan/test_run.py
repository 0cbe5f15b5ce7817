"""run(scenario) on a scan cut short: a lobe that recorded nothing is one line naming it."""

import pytest

from rsv_drake.apps.scan.run import run
from rsv_drake.errors import RsvError
from rsv_drake.scenario import load_scenario


def test_a_scan_ended_by_its_time_limit_before_a_lobe_recorded_names_the_lobe():
    scenario = load_scenario(
        scenario_name="OracleScan",
        data="recorder: null\nscan: {lobes: [left], max_sim_time_s: 1.0}\nsafety: null",
    )
    with pytest.raises(RsvError, match="the left lobe has 0 recorded frames: the sweep found"):
        run(scenario)

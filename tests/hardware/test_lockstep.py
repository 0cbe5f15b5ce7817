"""The lockstep runner refuses what it cannot do (the run itself: notebook 5's test)."""

import pytest

from rsv_drake.apps.lockstep import lockstep_scenario, run_contact_lockstep
from rsv_drake.errors import RsvError
from rsv_drake.scenario import LcmIiwa


def test_lockstep_is_memq_only():
    sc = lockstep_scenario("memq://x", status_timeout_s=0.3)
    assert isinstance(sc.robot, LcmIiwa) and sc.robot.lcm_url == "memq://x"
    assert sc.ultrasound.lcm_url == "memq://x" and sc.robot.status_timeout_s == 0.3
    with pytest.raises(RsvError, match="in-memory LCM queue"):
        lockstep_scenario("udpm://239.255.76.67:7667?ttl=0")
    with pytest.raises(RsvError, match="t_end_s must be > 0"):
        run_contact_lockstep("memq://y", t_end_s=0.0)

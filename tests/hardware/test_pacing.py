"""The slipping pacer ends exactly at its target: ``rsv scan --hardware --max-sim-time`` once
looped forever at a time a rounding error short of the limit."""

from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import LeafSystem

from rsv_drake.hardware.pacing import SlippingPacer


def test_advance_to_lands_on_the_target_even_from_a_rounding_error_short_of_it():
    sim = Simulator(LeafSystem())
    sim.set_target_realtime_rate(1e6)  # paced, but never waits
    sim.Initialize()
    pacer = SlippingPacer(sim)
    t = 0.0
    for _ in range(60):  # 0.1 s chunks, as run() advances: the sum is not 6.0 exactly
        t += 0.1
        pacer.advance_to(t)
    assert sim.get_context().get_time() == t
    pacer.advance_to(6.0)
    assert sim.get_context().get_time() == 6.0
    sim.get_mutable_context().SetTime(7.0 - 1e-13)
    sim.Initialize()
    pacer.reset()
    pacer.advance_to(7.0)  # returned at once here and left the time short of 7.0
    assert sim.get_context().get_time() == 7.0

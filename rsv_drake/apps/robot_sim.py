"""``rsv robot-sim``: a separate process that plays the robot and the scanner over LCM.

As Drake's ``hardware_sim``: our simulation station (plant with the iiwa14, the probe and the
compliant neck, Drake's simulated iiwa driver in the scenario's torque mode) behind the real
robot's LCM interface. Commands ``lcmt_iiwa_command`` are read from ``IIWA_COMMAND``
(IiwaCommandReceiver) and status ``lcmt_iiwa_status`` is published on ``IIWA_STATUS`` every
``kIiwaLcmStatusPeriod`` (IiwaStatusSender, stamped with this process's simulation time).
Ultrasound frames from the station's UltrasoundImageSynthesizer (the scenario's phantom, contact
aware) go out on ``US_IMAGE`` (``lcmt_image``, see :mod:`rsv_drake.hardware.lcm_images`) on
their own bus; or, with ``igtl`` (``rsv robot-sim --igtl``), over OpenIGTLink as a PlusServer
sends them (:class:`~rsv_drake.hardware.igtl_publisher.IgtlPublisher`: IMAGE ``Image_Reference``
with its image-to-reference matrix and TRANSFORM ``ProbeToReference``, the true probe pose in
the phantom frame N, stamped with the host's UTC time of the frame), for ``ultrasound:
!IgtlImages {}``.

The arm starts at rest in the scenario's placement configuration (the probe face on the
undeformed skin over the lobe, as the operator places it), the same configuration that the
application computes; or, with ``X_WP_init`` (``rsv robot-sim --seed N``), at the placement
``rsv scan --seed N`` starts from (``Scenario.initial_placements()[0]``), as the operator
would have left the probe for a hardware scan. The simulator paces at real time and slips after
a stall instead of catching up (:mod:`rsv_drake.hardware.pacing`), as a real robot's time would.

With ``driver_rules`` (``rsv robot-sim --driver-rules``) the robot side is drake-iiwa-driver's
rather than Drake's simulated driver's: a
:class:`~rsv_drake.hardware.driver_system.DriverRulesSystem` takes the commands and publishes the
status at the driver's period (1 ms for ``kuka_driver --torque_only --time_step=0.001``; the
plant then steps at that period too when its own step is longer), and keeps the driver's start
guard, command expiry with its holding controller, external-torque limits and joint limits
(:mod:`rsv_drake.hardware.driver_rules`). An abort or a stop ends the serving as it ends the
real driver: no more status, and :func:`run_robot_sim` returns with the stop in its summary.
"""

from __future__ import annotations

import copy
import signal
import sys
import time
from dataclasses import dataclass

import numpy as np
from drake import lcmt_iiwa_command, lcmt_iiwa_status
from pydrake.lcm import DrakeLcmInterface
from pydrake.manipulation import (
    IiwaCommandReceiver,
    IiwaStatusSender,
    ParseIiwaControlMode,
    kIiwaLcmStatusPeriod,
)
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Diagram, DiagramBuilder, LeafSystem
from pydrake.systems.lcm import LcmInterfaceSystem, LcmPublisherSystem, LcmSubscriberSystem

from rsv_drake.errors import RsvError
from rsv_drake.hardware.driver_rules import DriverRules, describe_driver_event, driver_report
from rsv_drake.hardware.driver_system import DriverRulesSystem
from rsv_drake.hardware.igtl_publisher import AddIgtlPublisher, IgtlPublisher, IgtlPublisherConfig
from rsv_drake.hardware.lcm_bus import COMMAND_CHANNEL, IMAGE_CHANNEL, STATUS_CHANNEL, get_lcm
from rsv_drake.hardware.lcm_images import UsImageLcmPublisher
from rsv_drake.hardware.pacing import SlippingPacer
from rsv_drake.hardware.priority import check_priority, set_realtime_priority
from rsv_drake.progress import ProgressLine
from rsv_drake.robot.models import make_controller_plant
from rsv_drake.robot.placement import solve_placement_ik
from rsv_drake.scenario import Scenario, as_simulation
from rsv_drake.station import MakeStation, station_plant
from rsv_drake.timing import CPU


class _Clock(LeafSystem):
    """Outputs the context time (s): the robot's clock for the status stamps."""

    def __init__(self):
        super().__init__()
        self.DeclareVectorOutputPort("time", 1, lambda c, out: out.SetAtIndex(0, c.get_time()))


@dataclass
class RobotSim:
    """The robot-sim diagram and its named parts."""

    diagram: Diagram
    station: Diagram
    q_init: np.ndarray  # the placement configuration (rad) the arm starts in
    # "station" (the station's ultrasound synthesizer on US_IMAGE), "station (OpenIGTLink)" or
    # "none"
    image_source: str
    igtl: IgtlPublisher | None = None  # the OpenIGTLink server of the frames
    driver: DriverRulesSystem | None = None  # the driver's rules (None: Drake's driver only)
    status_period_s: float = kIiwaLcmStatusPeriod  # the status period (s)

    def close(self) -> None:
        """Stop the OpenIGTLink server's threads and close its sockets, and the synthesizer's
        worker thread (idempotent)."""
        from rsv_drake.apps.scan.diagram import close_systems

        close_systems(self.diagram)


def build_robot_sim(
    scenario: Scenario,
    *,
    lcm: DrakeLcmInterface,
    image_lcm: DrakeLcmInterface | None = None,
    image_rate_hz: float = 30.0,
    add_lcm_interface: bool = True,
    X_WP_init: RigidTransform | None = None,
    igtl: IgtlPublisherConfig | None = None,
    driver_rules: DriverRules | None = None,
) -> RobotSim:
    """The robot-sim diagram for ``scenario`` (``!SimIiwa`` or ``!LcmIiwa``: the plant is the same).

    Args:
        scenario: the scenario; its driver's control mode is the one the robot accepts.
        lcm: the robot's bus (status out, commands in).
        image_lcm: the frames' bus (default: ``lcm``).
        image_rate_hz: frame rate of the station's ultrasound synthesizer when the scenario
            has no ``ultrasound`` of its own (which then keeps its rate); 0: send no frames.
        add_lcm_interface: add an LcmInterfaceSystem (leave False when another diagram in the
            same process already services ``lcm``).
        X_WP_init: the probe pose the arm starts at (default: the scenario's placement).
        igtl: serve the frames over OpenIGTLink with this server (IMAGE and TRANSFORM only, as
            a PlusServer) instead of on US_IMAGE; close it after the run (``RobotSim.close``).
        driver_rules: play drake-iiwa-driver's rules (torque-only mode only) at their status
            period; the plant steps at that period when its own step is longer.

    Raises:
        RsvError: impossible ``driver_rules``, or rules for a mode other than torque-only.
    """
    sim = as_simulation(scenario, image_rate_hz=image_rate_hz)
    if image_rate_hz <= 0:
        sim.ultrasound = None
    mode = ParseIiwaControlMode(sim.robot.driver.control_mode)
    status_period = kIiwaLcmStatusPeriod
    if driver_rules is not None:
        driver_rules.validate()
        if sim.robot.driver.control_mode != "torque_only":
            raise RsvError(
                "driver rules are kuka_driver --torque_only's: the scenario's control mode is "
                f"{sim.robot.driver.control_mode}, use torque_only"
            )
        status_period = driver_rules.status_period_s
        # The status reports the plant's state of each driver cycle.
        sim.plant_config.time_step = min(sim.plant_config.time_step, status_period)
    builder = DiagramBuilder()
    image_lcm = lcm if image_lcm is None else image_lcm
    if add_lcm_interface:
        builder.AddNamedSystem("lcm", LcmInterfaceSystem(lcm))
        if image_lcm is not lcm:
            builder.AddNamedSystem("image_lcm", LcmInterfaceSystem(image_lcm))
    # The frames are made in a worker thread: the status never waits for a frame (on an
    # in-memory bus, the lockstep runs, each frame appears the scanner's modelled latency after
    # its instant, deterministically, as in the in-process scan).
    in_memory = lcm.get_lcm_url().startswith("memq://")
    station = builder.AddNamedSystem(
        "station",
        MakeStation(
            sim,
            background_imaging=True,
            modelled_imaging_latency=in_memory,
        ),
    )
    n = 7

    driver = None
    if driver_rules is None:
        command_sub = builder.AddNamedSystem(
            "iiwa.command_subscriber",
            LcmSubscriberSystem.Make(
                COMMAND_CHANNEL, lcmt_iiwa_command, lcm, use_cpp_serializer=True
            ),
        )
        receiver = builder.AddNamedSystem("iiwa.command_receiver", IiwaCommandReceiver(n, mode))
        builder.Connect(command_sub.get_output_port(), receiver.GetInputPort("lcmt_iiwa_command"))
        builder.Connect(
            station.GetOutputPort("iiwa.position_measured"),
            receiver.GetInputPort("position_measured"),
        )
        builder.Connect(receiver.GetOutputPort("torque"), station.GetInputPort("iiwa.torque"))
    else:
        driver = builder.AddNamedSystem(
            "iiwa.driver_rules",
            DriverRulesSystem(
                driver_rules,
                lcm=lcm,
                command_channel=COMMAND_CHANNEL,
                status_channel=STATUS_CHANNEL,
            ),
        )
        for name in ("position_measured", "velocity_estimated", "torque_external"):
            builder.Connect(station.GetOutputPort(f"iiwa.{name}"), driver.GetInputPort(name))
        builder.Connect(driver.GetOutputPort("torque"), station.GetInputPort("iiwa.torque"))

    status = builder.AddNamedSystem("iiwa.status_sender", IiwaStatusSender(n))
    clock = builder.AddNamedSystem("clock", _Clock())
    builder.Connect(clock.get_output_port(), status.GetInputPort("time_measured"))
    # Torque only: no position is commanded; the status reports the measured one, as the
    # real driver does in that mode.
    builder.Connect(
        station.GetOutputPort("iiwa.position_measured"), status.GetInputPort("position_commanded")
    )
    for name in ("position_measured", "velocity_estimated", "torque_commanded", "torque_external"):
        builder.Connect(station.GetOutputPort(f"iiwa.{name}"), status.GetInputPort(name))
    # Drake's simulated driver measures the torque it commands.
    builder.Connect(
        station.GetOutputPort("iiwa.torque_commanded"), status.GetInputPort("torque_measured")
    )
    if driver is None:
        status_pub = builder.AddNamedSystem(
            "iiwa.status_publisher",
            LcmPublisherSystem.Make(
                STATUS_CHANNEL,
                lcmt_iiwa_status,
                lcm,
                publish_period=kIiwaLcmStatusPeriod,
                use_cpp_serializer=True,
            ),
        )
        builder.Connect(status.get_output_port(), status_pub.get_input_port())
    else:  # the driver publishes while it serves
        builder.Connect(status.get_output_port(), driver.GetInputPort("status"))

    image_source, publisher = "none", None
    if sim.ultrasound is not None and igtl is not None:
        image_source = "station (OpenIGTLink)"
        plus = copy.deepcopy(igtl)
        plus.mask_device = plus.force_device = ""  # a PlusServer has no segmenter or force
        publisher = AddIgtlPublisher(
            builder,
            plus,
            image=station.GetOutputPort("us.image"),
            image_time=station.GetOutputPort("us.image_time"),
            pose=station.GetOutputPort("probe.pose_true"),  # the tracker of a simulated world
            image_to_probe_mm=sim.ultrasound.geometry().image_to_probe_mm,
            X_WN=sim.X_WN(),
            frame_period_s=kIiwaLcmStatusPeriod,  # every frame, one status period after it
            frame_offset_s=0.0,
            pose_period_s=kIiwaLcmStatusPeriod,
        )
    elif sim.ultrasound is not None:
        image_source = "station"
        pub = builder.AddNamedSystem(
            "us.image_publisher",
            UsImageLcmPublisher(image_lcm, IMAGE_CHANNEL, poll_period_s=kIiwaLcmStatusPeriod),
        )
        builder.Connect(station.GetOutputPort("us.image"), pub.GetInputPort("us.image"))
        builder.Connect(station.GetOutputPort("us.image_time"), pub.GetInputPort("us.image_time"))

    controller_plant = make_controller_plant(
        probe=sim.probe, probe_mass_scale=sim.probe_model_mass_scale
    )
    q_init = solve_placement_ik(
        controller_plant,
        sim.skin_target_pose() if X_WP_init is None else X_WP_init,
        np.asarray(sim.placement.q_nominal, dtype=float),
    )
    diagram = builder.Build()
    diagram.set_name("robot_sim")
    return RobotSim(diagram, station, q_init, image_source, publisher, driver, status_period)


def driver_state(rs: RobotSim, context):
    """The driver rules' :class:`~rsv_drake.hardware.driver_rules.DriverState` in the root
    ``context``, or None without driver rules."""
    if rs.driver is None:
        return None
    return rs.driver.driver_state(rs.driver.GetMyContextFromRoot(context))


def driver_summary(rs: RobotSim, context) -> dict | None:
    """:func:`~rsv_drake.hardware.driver_rules.driver_report` of the run in the root
    ``context`` (None without driver rules)."""
    state = driver_state(rs, context)
    if state is None:
        return None
    return driver_report(rs.driver.rules, state, t_now=context.get_time())


def place_arm(rs: RobotSim, context) -> None:
    """Put the simulated arm at rest in the placement configuration (``context``: root)."""
    plant = station_plant(rs.station)
    plant_context = plant.GetMyMutableContextFromRoot(context)
    iiwa = plant.GetModelInstanceByName("iiwa")
    plant.SetPositions(plant_context, iiwa, rs.q_init)
    plant.SetVelocities(plant_context, iiwa, np.zeros(len(rs.q_init)))


def run_robot_sim(
    scenario: Scenario,
    *,
    lcm_url: str,
    image_lcm_url: str,
    duration_s: float = float("inf"),
    image_rate_hz: float = 30.0,
    realtime_rate: float = 1.0,
    progress: bool = True,
    X_WP_init: RigidTransform | None = None,
    igtl: IgtlPublisherConfig | None = None,
    driver_rules: DriverRules | None = None,
    realtime_priority: int = 0,
) -> dict:
    """Run robot-sim in this process until ``duration_s``, SIGINT / SIGTERM, or (with
    ``driver_rules``) the driver's abort or stop.

    ``X_WP_init``: where the arm starts; ``igtl``: serve the frames over OpenIGTLink;
    ``driver_rules``: play the real driver's rules (see :func:`build_robot_sim`);
    ``realtime_priority``: SCHED_FIFO priority of this thread, which steps the plant (0: the
    default scheduler; the frame worker stays on the default). With
    ``progress`` each rule that fires is one line on stderr as it fires.

    Returns:
        A summary: simulated time (s), wall time (s), stalls, image source, and ``driver``:
        :func:`driver_summary` (None without driver rules), whose ``stop`` says why the run
        ended early.
    """
    if not realtime_rate > 0:
        raise RsvError("--realtime-rate must be > 0")
    check_priority(realtime_priority, "--realtime-priority")
    import cv2

    cv2.setNumThreads(1)  # the image filters must not take the plant's core
    lcm = get_lcm(lcm_url)
    rs = build_robot_sim(
        scenario,
        lcm=lcm,
        image_lcm=get_lcm(image_lcm_url),
        image_rate_hz=image_rate_hz,
        X_WP_init=X_WP_init,
        igtl=igtl,
        driver_rules=driver_rules,
    )
    simulator = Simulator(rs.diagram)
    simulator.set_target_realtime_rate(realtime_rate)
    context = simulator.get_mutable_context()
    place_arm(rs, context)
    if rs.image_source != "none":  # compile the image kernels before serving the bus
        synth = rs.station.GetSubsystemByName("ultrasound")
        st_ctx = rs.station.GetMyContextFromRoot(context)
        synth.compute_frame(
            rs.station.GetOutputPort("probe.pose_true").Eval(st_ctx),
            rs.station.GetOutputPort("contact_results").Eval(st_ctx),
        )
    set_realtime_priority(realtime_priority, what="--realtime-priority")
    stop = {"now": False}

    def _stop(signum, frame):
        stop["now"] = True

    old = {s: signal.signal(s, _stop) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        simulator.Initialize()
        pacer = SlippingPacer(simulator)
        CPU.reset()
        cpu0 = time.process_time()
        wall0 = time.perf_counter()
        if progress:
            frames = IMAGE_CHANNEL if rs.igtl is None else f"OpenIGTLink {igtl.host}:{rs.igtl.port}"
            print(
                f"robot-sim: serving {STATUS_CHANNEL}/{COMMAND_CHANNEL} on {lcm_url}, frames on "
                f"{frames} (images: {rs.image_source})",
                file=sys.stderr,
                flush=True,
            )
            if rs.driver is not None:
                r = rs.driver.rules
                print(
                    f"robot-sim: driver rules: status every {r.status_period_s * 1e3:g} ms (the "
                    f"plant steps {station_plant(rs.station).time_step() * 1e3:g} ms), start guard "
                    f"{r.start_command_guard_s:g} s, command expiry "
                    f"{'off' if r.command_expire_s is None else f'{r.command_expire_s:g} s'}, "
                    f"torque limits {'off' if r.ext_trq_limit_nm is None else 'on'}, joint limits "
                    f"{'off' if r.joint_limit_margin_deg is None else 'on'}",
                    file=sys.stderr,
                    flush=True,
                )
        t_next_print = 0.0
        line = ProgressLine(enabled=progress)
        events_shown = 0
        while not stop["now"] and context.get_time() < duration_s:
            pacer.advance_to(min(duration_s, context.get_time() + 0.1))
            state = driver_state(rs, context)
            if state is not None:
                for event in state.events[events_shown:]:
                    if progress:
                        line.break_line()
                        print(
                            f"robot-sim: t = {event.time:7.3f} s  driver: "
                            f"{describe_driver_event(event)}",
                            file=sys.stderr,
                            flush=True,
                        )
                events_shown = len(state.events)
                if not state.serving:
                    break
            if progress and context.get_time() >= t_next_print:
                line.show(
                    f"robot-sim: t = {context.get_time():7.2f} s  stalls {pacer.slips} "
                    f"({pacer.slipped_s * 1e3:.0f} ms slipped)"
                )
                t_next_print += 1.0
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        rs.close()
    line.close()
    wall = time.perf_counter() - wall0
    synth = (
        rs.station.GetSubsystemByName("ultrasound")
        if rs.station.HasSubsystemNamed("ultrasound")
        else None
    )
    return {
        "cpu": CPU.report(context.get_time(), time.process_time() - cpu0),
        "synthesizer": None if synth is None else synth.background_summary(),
        "sim_time_s": context.get_time(),
        "wall_time_s": wall,
        "realtime_rate": context.get_time() / wall if wall > 0 else None,
        "stalls": pacer.slips,
        "slipped_s": pacer.slipped_s,
        "image_source": rs.image_source,
        "status_period_s": rs.status_period_s,
        "plant_time_step_s": station_plant(rs.station).time_step(),
        "driver": driver_summary(rs, context),
        "lcm_url": lcm_url,
        "image_lcm_url": image_lcm_url,
        "igtl": None
        if rs.igtl is None
        else {
            "host": igtl.host,
            "port": rs.igtl.port,
            "frames_submitted": rs.igtl.server.frames_submitted,
            "frames_sent": rs.igtl.server.frames_sent,
            "frames_dropped": rs.igtl.server.frames_dropped,
            "clients_total": rs.igtl.server.clients_total,
        },
    }

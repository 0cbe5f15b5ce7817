"""Benchmark: OpenIGTLink in and out over loopback (frames received vs sent, latency per frame).

Usage:
    python benchmarks/bench_igtl.py loopback [--seconds S] [--rate HZ] [--json OUT]
    python benchmarks/bench_igtl.py scan [--sim-time S] [--json OUT]

``loopback``, in: a pyigtl server in another process (the PlusServer stand-in) sends ``--rate``
Hz IMAGE ``Image_Reference`` frames of robot-sim's size (900 x 254, 8-bit) and TRANSFORM
``ProbeToReference``, each stamped with the host's UTC time as it sends it; ``!IgtlImages``
(``host_clock``) in a diagram paced at real time takes them. Per frame: the latency from the
stamp to the loop's update that took the frame (host clock), and the error of its
``us.image_time`` against the frame's true time on the loop's clock (the loop time at which the
host clock read the stamp, interpolated between the updates around it), beside the error that
stamping frames at their arrival would make. Out: ``IgtlPublisher`` in a paced diagram sends
the same frames, with their ImageToReference, the probe TRANSFORM, a mask IMAGE and the force
STRING, to a pyigtl client in another process; per frame: the latency from the frame's stamp
(its time on the host clock) to its arrival at the client.

``scan``: ``rsv scan --igtl-port`` (a subprocess: the command line itself) runs a short
simulated scan (one lobe, oracle, quick guidance, 10 Hz) while a pyigtl client here receives
the stream; then every recorded frame (``read_sweep_log``) is looked up among the received ones
by its time stamp, and its pixels and ImageToReference are compared with the recording's (poses
X_WP interpolated at the frame's time, composed with X_NW and the calibration).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SHAPE = (900, 254)  # robot-sim's frames


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _stats(values_s) -> dict:
    v = np.asarray(values_s, float) * 1e3
    if v.size == 0:
        return {"n": 0}
    return {
        "n": int(v.size),
        "median_ms": float(np.median(v)),
        "p95_ms": float(np.percentile(v, 95)),
        "max_ms": float(v.max()),
    }


def _frames(n: int) -> np.ndarray:
    rng = np.random.default_rng(0)
    return rng.integers(0, 256, (n, *SHAPE), dtype=np.uint8)


# -- in: a pyigtl server process plays frames into !IgtlImages --------------------------------


def _plus_server(port: int, n: int, rate_hz: float, out: mp.Queue) -> None:
    import pyigtl

    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    server = pyigtl.OpenIGTLinkServer(port=port, local_server=True)
    for s, h in before.items():  # pyigtl's constructor leaves its own handlers installed
        signal.signal(s, h)
    deadline = time.time() + 20
    while not server.is_connected() and time.time() < deadline:
        time.sleep(0.01)
    time.sleep(0.2)
    frames = _frames(min(n, 60))
    stamps = []
    t0 = time.perf_counter()
    for k in range(n):
        time.sleep(max(0.0, t0 + k / rate_hz - time.perf_counter()))
        stamp = time.time()
        image = pyigtl.ImageMessage(
            frames[k % len(frames)][np.newaxis], timestamp=stamp, device_name="Image_Reference"
        )
        pose = np.eye(4)
        pose[0, 3] = 0.5 * k
        tfm = pyigtl.TransformMessage(pose, timestamp=stamp, device_name="ProbeToReference")
        server.send_message(image, wait=False)
        server.send_message(tfm, wait=True)
        stamps.append(stamp)
    time.sleep(0.5)
    out.put(stamps)
    server.stop()


def _bench_in(seconds: float, rate_hz: float) -> dict:
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder, LeafSystem

    from rsv_drake.hardware.igtl_images import IgtlImages

    n = int(seconds * rate_hz)
    port = _free_port()
    queue = mp.get_context("spawn").Queue()
    proc = mp.get_context("spawn").Process(target=_plus_server, args=(port, n, rate_hz, queue))
    proc.start()

    class Taker(LeafSystem):
        """Logs every update's host and loop time, and each new frame with its image time."""

        def __init__(self):
            super().__init__()
            self.clock, self.rows = [], []
            self._t = self.DeclareVectorInputPort("t", 1)
            self._d = self.DeclareVectorInputPort("d", 1)
            self.DeclarePeriodicPublishEvent(0.005, 0.001, self._log)

        def _log(self, context):
            host, loop = time.time(), context.get_time()
            self.clock.append((host, loop))
            t = float(self._t.Eval(context)[0])
            if t >= 0 and (not self.rows or t != self.rows[-1][2]):
                self.rows.append((host, loop, t, float(self._d.Eval(context)[0])))

    builder = DiagramBuilder()
    source = IgtlImages(port=port, image_shape=list(SHAPE), connect_timeout_s=30.0)
    ports = source.add_to(builder, poll_period_s=0.005)
    taker = builder.AddSystem(Taker())
    builder.Connect(ports["us.image_time"], taker.get_input_port(0))
    builder.Connect(ports["us.image_device_time"], taker.get_input_port(1))
    for name in ("us.frames_received", "us.dropped_frames"):
        builder.ExportOutput(ports[name], name)
    diagram = builder.Build()
    sim = Simulator(diagram)
    sim.set_target_realtime_rate(1.0)
    sim.Initialize()
    ctx = sim.get_mutable_context()
    stamps = None
    while stamps is None:  # until the sender has sent everything (and half a second more)
        sim.AdvanceTo(ctx.get_time() + 0.5)
        if not queue.empty():
            stamps = queue.get()
            sim.AdvanceTo(ctx.get_time() + 0.5)
    proc.join(10)
    receiver = diagram.GetSubsystemByName("us.igtl_receiver")
    received = int(diagram.GetOutputPort("us.frames_received").Eval(ctx)[0])
    dropped = int(diagram.GetOutputPort("us.dropped_frames").Eval(ctx)[0])
    receiver.close()
    rows, clock = np.array(taker.rows), np.array(taker.clock)
    latency = rows[:, 0] - rows[:, 3]  # host time at the update that took it - stamp
    # The loop's time when the host clock read the stamp (the frame's acquisition on the loop's
    # clock, interpolated between the updates around it: the pacing lags and catches up): the
    # frame's true time. us.image_time against it, and what arrival stamping would give.
    truth = np.interp(rows[:, 3], clock[:, 0], clock[:, 1])
    return {
        "frames_sent": len(stamps),
        "frames_received": received,
        "frames_dropped": dropped,
        "latency_stamp_to_loop": _stats(latency),
        "image_time_error": _stats(np.abs(rows[:, 2] - truth)),
        "arrival_time_error": _stats(np.abs(rows[:, 1] - truth)),
    }


# -- out: IgtlPublisher to a pyigtl client process ---------------------------------------------


def _client(port: int, out: mp.Queue, stop: mp.Event) -> None:
    import pyigtl

    class Log(dict):
        def __init__(self):
            super().__init__()
            self.rows = []

        def __setitem__(self, key, value):
            self.rows.append((time.time(), value.device_name, value.timestamp))
            super().__setitem__(key, value)

    client = pyigtl.OpenIGTLinkClient(host="127.0.0.1", port=port, start_now=False)
    client.incoming_messages = Log()
    client.start()
    stop.wait(120)
    client.stop()
    out.put(client.incoming_messages.rows)


def _bench_out(seconds: float, rate_hz: float) -> dict:
    from pydrake.common.value import AbstractValue
    from pydrake.math import RigidTransform
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder, LeafSystem
    from pydrake.systems.primitives import ConstantValueSource, ConstantVectorSource

    from rsv_drake.hardware.igtl_publisher import AddIgtlPublisher, IgtlPublisherConfig
    from rsv_drake.scenario import SimUltrasound

    frames = _frames(60)

    class Scanner(LeafSystem):
        def __init__(self):
            super().__init__()
            self._s = self.DeclareDiscreteState(np.array([-1.0, -1.0]))
            self.DeclarePeriodicDiscreteUpdateEvent(1 / rate_hz, 0.0, self._frame)
            self.DeclareVectorOutputPort(
                "t", 1, lambda c, o: o.SetAtIndex(0, c.get_discrete_state(self._s).value()[0])
            )
            self.DeclareAbstractOutputPort(
                "image",
                lambda: AbstractValue.Make(frames[0]),
                lambda c, o: o.set_value(
                    frames[int(max(c.get_discrete_state(self._s).value()[1], 0)) % 60]
                ),
            )

        def _frame(self, context, state):
            n = context.get_discrete_state(self._s).value()[1] + 1
            state.get_mutable_vector(self._s).SetFromVector([context.get_time(), n])

    port = _free_port()
    ctx_mp = mp.get_context("spawn")
    queue, stop = ctx_mp.Queue(), ctx_mp.Event()
    proc = ctx_mp.Process(target=_client, args=(port, queue, stop))
    proc.start()
    builder = DiagramBuilder()
    scanner = builder.AddSystem(Scanner())
    pose = builder.AddSystem(ConstantValueSource(AbstractValue.Make(RigidTransform([0.6, 0, 0.2]))))
    mask = builder.AddSystem(
        ConstantValueSource(AbstractValue.Make((frames[0] > 128).astype(np.uint8)))
    )
    force = builder.AddSystem(ConstantVectorSource([5.0]))
    pub = AddIgtlPublisher(
        builder,
        IgtlPublisherConfig(port=port, wait_for_client_s=30.0),
        image=scanner.GetOutputPort("image"),
        image_time=scanner.GetOutputPort("t"),
        pose=pose.get_output_port(),
        mask=mask.get_output_port(),
        force=force.get_output_port(),
        image_to_probe_mm=SimUltrasound().geometry().image_to_probe_mm,
        X_WN=RigidTransform([0.62, 0.0, 0.2]),
        frame_period_s=1 / 30,
        frame_offset_s=0.006,
        pose_period_s=0.005,
    )
    diagram = builder.Build()
    sim = Simulator(diagram)
    sim.set_target_realtime_rate(1.0)
    sim.Initialize()
    sim.AdvanceTo(seconds)
    published = pub.frames_published(pub.GetMyContextFromRoot(sim.get_context()))
    pub.close()  # sends what is queued first
    time.sleep(0.5)
    stop.set()
    rows = queue.get(timeout=60)
    proc.join(10)
    images = [(t, s) for t, d, s in rows if d == "Image_Reference"]
    forces = [r for r in rows if r[1] == "ContactForce"]
    return {
        "frames_published": published,
        "frames_received": len(images),
        "force_strings_received": len(forces),
        "frames_dropped_by_server": pub.server.frames_dropped,
        "latency_stamp_to_client": _stats([t - s for t, s in images]),
    }


# -- scan: rsv scan --igtl-port to a pyigtl client here ----------------------------------------


def _bench_scan(sim_time_s: float) -> dict:
    import pyigtl

    from rsv_drake.reconstruction.interpolation import interpolate_poses
    from rsv_drake.recording.sweep_log import read_sweep_log
    from rsv_drake.scenario import load_scenario

    port = _free_port()
    out = Path(tempfile.mkdtemp(prefix="bench_igtl_scan_")) / "scan"
    quick = (
        "{step_m: 0.01, speed_m_per_s: 0.03, presence_window_s: 0.4, min_frames_in_window: 3, "
        "settle_s: 0.5}"
    )
    text = (
        f"ultrasound: {{rate_hz: 10.0}}\nguidance: {quick}\n"
        "igtl: {time_stamps: loop_clock, wait_for_client_s: 60.0, max_queued_frames: 1000}"
    )
    cmd = [sys.executable, "-m", "rsv_drake.cli", "scan", "--igtl-port", str(port)]
    cmd += ["--segmenter", "oracle", "--lobes", "right", "--seed", "3", "--no-figures"]
    cmd += ["--max-sim-time", str(sim_time_s), "--out", str(out), "--scenario-text", text]

    class Log(dict):
        def __init__(self):
            super().__init__()
            self.log = []

        def __setitem__(self, key, value):
            self.log.append(value)
            super().__setitem__(key, value)

    client = pyigtl.OpenIGTLinkClient(host="127.0.0.1", port=port, start_now=False)
    client.incoming_messages = Log()
    client.start()
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    t0 = time.time()
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT, timeout=1800)
    wall = time.time() - t0
    client.stop()
    with client.lock_incoming_messages:
        messages = list(client.incoming_messages.log)
    images = {round(m.timestamp, 6): m for m in messages if m.device_name == "Image_Reference"}
    poses = {round(m.timestamp, 6): m for m in messages if m.device_name == "ProbeToReference"}
    log = read_sweep_log(out / "recording")
    report = json.loads((out / "report.json").read_text())
    scenario = load_scenario(data=report["scenario"], defaults=None)
    X_NW = scenario.X_WN().inverse().GetAsMatrix4()
    calib = scenario.ultrasound.geometry().image_to_probe_mm
    X_WP, _ = interpolate_poses(log.pose_times, log.X_WP, log.frame_times)
    found, same_pixels, err_image, err_pose = 0, 0, [], []
    for k, t in enumerate(log.frame_times):
        m = images.get(round(float(t), 6))
        if m is None:
            continue
        found += 1
        same_pixels += int(np.array_equal(m.image[0], log.images[k]))
        X_NP = X_NW @ X_WP[k]
        X_NP[:3, 3] *= 1e3
        err_image.append(np.abs(m.ijk_to_world_matrix - X_NP @ calib).max())
        err_pose.append(np.abs(poses[round(float(t), 6)].matrix - X_NP).max())
    return {
        "command": " ".join(cmd[1:]),
        "returncode": r.returncode,
        "last_line": (r.stdout.strip().splitlines() or [""])[-1],
        "wall_s": wall,
        "frames_received": len(images),
        "frames_recorded": int(log.frame_times.size),
        "recorded_frames_received": found,
        "recorded_frames_same_pixels": same_pixels,
        "max_image_to_reference_error_mm": float(max(err_image, default=np.nan)),
        "max_probe_to_reference_error_mm": float(max(err_pose, default=np.nan)),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="what", required=True)
    lb = sub.add_parser("loopback")
    lb.add_argument("--seconds", type=float, default=10.0)
    lb.add_argument("--rate", type=float, default=30.0)
    lb.add_argument("--json", type=Path)
    sc = sub.add_parser("scan")
    sc.add_argument("--sim-time", type=float, default=4.5)
    sc.add_argument("--json", type=Path)
    args = parser.parse_args()
    from rsv_drake.machine import describe_machine, machine_info

    print(describe_machine(machine_info()))
    if args.what == "loopback":
        result = {
            "in": _bench_in(args.seconds, args.rate),
            "out": _bench_out(args.seconds, args.rate),
        }
    else:
        result = {"scan": _bench_scan(args.sim_time)}
    print(json.dumps(result, indent=2))
    if args.json:
        args.json.write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

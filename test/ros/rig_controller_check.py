"""Run inside a network namespace (test_can_chain.py): rig_controller against virtual_rig.

One process holds /can_bridge and /controller; the probe watches the topics,
sets parameters as ``ros2 param set`` does and calls the services. Prints one
JSON object. ``RIG_LOOP_INTERFACE`` udp_multicast (the default): the Python
loop in the CAN thread; udp_frames: the compiled rig cycle (loop_kernel auto).
"""

from __future__ import annotations

import json
import os
import signal
import sys
import time
from pathlib import Path

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from rosutil import bus_spy, set_params, trigger, udp_can_rig

from ehydraulic_control.tools.processes import NodeProcess, node_group, ros_probe, spin_until

# the OS refuses what the loop asks for: no CAP_SYS_NICE (SCHED_FIFO), no CAP_IPC_LOCK
# (mlockall past RLIMIT_MEMLOCK)
REFUSING = ("setpriv", "--bounding-set=-sys_nice,-ipc_lock", "--")


def before_fault(status: list[dict[str, float]]) -> list[dict[str, float | None]]:
    """How the loop got to its fault: the run up to it, coarsely."""
    fault = next((k for k, v in enumerate(status) if v.get("state") == 3.0), len(status))
    return [{k: v.get(k) for k in ("x_p", "x_d", "i_v", "state")}
            for v in status[max(0, fault - 400):fault + 1:20]]


def main() -> None:
    domain = int(os.environ["ROS_DOMAIN_ID"])
    interface = os.environ.get("RIG_LOOP_INTERFACE", "udp_multicast")
    # the gain a live change is seen by: the Python loop's status carries the cascade's
    # k_p, the compiled cycle's the PID gains it ran with
    gain = "pid.p" if interface == "udp_frames" else "k_p"
    logs, bus = udp_can_rig("rig-controller-", interface)
    out: dict[str, object] = {}
    status: list[dict[str, float]] = []
    stamps: dict[str, list[int]] = {"status": [], "current": [], "joints": []}

    def keep(name):
        def on(msg: JointState) -> None:
            stamps[name].append(msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec)
            if name == "status":
                status.append(dict(zip(msg.name, msg.position, strict=False)))
        return on

    diagnostics: dict[str, dict[str, str]] = {}

    def on_diagnostics(msg: DiagnosticArray) -> None:
        for s in msg.status:
            diagnostics[s.name] = {kv.key: kv.value for kv in s.values} | {
                "level": str(int.from_bytes(s.level, "little") if isinstance(s.level, bytes)
                             else s.level), "message": s.message}

    with bus_spy(0x201, keep=200, interface=interface) as rpdo, \
            ros_probe(domain, "rig_probe") as (node, executor), \
            node_group() as procs:  # rpdo: the valve's RPDO frames
        node.create_subscription(DiagnosticArray, "/diagnostics", on_diagnostics, 10)
        node.create_subscription(JointState, "/controller/status", keep("status"), 1000)
        node.create_subscription(JointState, "/ehydraulic/servovalve_current",
                                 keep("current"), 1000)
        node.create_subscription(JointState, "/ehydraulic/joint_states", keep("joints"), 1000)
        procs["virtual_rig"] = NodeProcess("virtual_rig", "--ros-args", *bus, "-p",
                                           "sync_loss_periods:=1000.0", domain=domain,
                                           log_dir=logs)
        procs["rig_controller"] = NodeProcess(
            "rig_controller", "--ros-args", *bus, "-p", "autostart:=true", "-p",
            "state_timeout_s:=5.0", "-p", "sync_mode:=periodic", "-p", "structure:=pid",
            "-p", "delay_samples:=1", "-p", "loop_fifo_priority:=50",
            # a loaded machine answers some SYNCs late and may stall the loop for tens of
            # ms: the overrun trip and the stale-data interlock have their own tests, and
            # so has the tracking interlock (a loaded CI run's PID lagged 5.027 mm, its
            # 5 mm default): 50 mm here, within the ±75 mm stroke
            "-p", "late_limit:=1000", "-p", "limits.stale_periods:=1000",
            "-p", "limits.tracking_error_max:=0.05",
            # and the compiled loop's front watch (2 s by default, its own test in
            # test_rig_cycle.py): a loaded machine stalled the front that long while the
            # rig was being killed, and the kernel tripped on the front, not the bridge
            "-p", "loop_front_timeout_s:=5.0",
            # the loop holds its position: a stall of the loop on a loaded machine (the
            # last set-point held) then leaves the valve near null, where during a step
            # it ran the piston 50 mm away; how well it tracks is benchmarks/' business
            "-p", "reference.type:=hold",
            # and a P loop of crossover p/ff = 1.1 rad/s (the shipped PID's is 167): a
            # loaded machine's Python loop steps a backlog of samples, up to the stale
            # interlock's second behind the rig, the valve holding the last current at
            # each SYNC meanwhile. A second of delay leaves this loop 26° of phase margin;
            # the shipped gains, and a tenth of them with the integrator (62 ms), rang up
            # to the tracking limit on loaded runs. This check is about the one process's
            # parameters, services, stamps and trips. The gain check (one sample of delay)
            # would refuse the pair's damping under 0.05: it is off
            "-p", "pid.p:=0.02", "-p", "pid.i:=0.0", "-p", "validate_gains:=false",
            "-p", "loop_lock_memory:=true", domain=domain, log_dir=logs, prefix=REFUSING)

        def running() -> bool:
            if not procs["rig_controller"].running():
                raise RuntimeError(procs["rig_controller"].log())
            return sum(s.get("state") == 2.0 for s in status) >= 300

        out["ran"] = spin_until(executor, running, 90.0, 0.05)
        if not out["ran"]:  # what it did instead: its states, and what it said
            out["states"] = sorted({s.get("state") for s in status} - {None})
            out["controller_then"] = diagnostics.get("controller", {}).get("message", "")
            out["bridge_then"] = diagnostics.get("can_bridge", {}).get("message", "")
            out["before_fault"] = before_fault(status)
        k_p = [s[gain] for s in status if gain in s][-1]
        # a lower gain: the set must show at a cycle boundary, and a PID that held keeps
        # holding with less gain, whatever delay a loaded machine gives the Python loop;
        # a higher one can take the loop past the delay it covers
        ok = set_params(node, executor, "/controller", [Parameter(gain, value=k_p * 0.75)])
        out["set_ok"], out["set_reason"] = ok[0].successful, ok[0].reason
        n = len(status)
        out["applied"] = spin_until(executor, lambda: any(
            s.get(gain) == k_p * 0.75 for s in status[n:]), 10.0, 0.05)
        bad = set_params(node, executor, "/controller", [Parameter("k_p", value=-1.0)])
        out["bad_ok"], out["bad_reason"] = bad[0].successful, bad[0].reason
        if interface == "udp_frames":  # a law the kernel does not run: refused, named
            law = set_params(node, executor, "/controller",
                             [Parameter("structure", value="force")])
            out["law_ok"], out["law_reason"] = law[0].successful, law[0].reason
        n = len(status)
        spin_until(executor, lambda: len(status) > n + 200, 10.0, 0.05)
        out["k_p_after_bad"] = sorted({s.get(gain) for s in status[n:]})
        hold = trigger(node, executor, "/controller/hold")
        out["hold"] = (hold.success, hold.message)
        if not hold.success:
            out["before_fault"] = before_fault(status)
        n = len(status)
        out["held"] = spin_until(executor, lambda: any(s.get("state") == 1.0
                                                       for s in status[n:]), 10.0, 0.05)
        # a loaded machine may match the probe's last two subscriptions late: each topic
        # still goes out every cycle, so wait for them (bounded) rather than assume
        spin_until(executor, lambda: min(len(stamps["joints"]), len(stamps["current"])) > 300,
                   20.0, 0.05)
        # counted where all three are heard: a subscription DDS matched later than the
        # others misses the first cycles, so a count over all of them would differ
        loop = (stamps["joints"], stamps["current"])  # one each per cycle, on its stamp
        start = max(v[0] for v in loop) if all(loop) else 0
        end = min(v[-1] for v in loop) if all(loop) else 0
        window = {k: [t for t in v if start <= t <= end] for k, v in stamps.items()}
        out["counts"] = {k: len(v) for k, v in window.items()}
        out["heard_from"] = {k: len(v) for k, v in stamps.items()}  # all, for the message
        # on the SYNC grid: a cycle's messages carry its sample's stamp, which a message
        # the probe lost under load does not change (state changes announced between
        # cycles are off it)
        joints = window["joints"]
        period = int(np.median(np.diff(joints))) if len(joints) > 2 else 1
        out["off_grid"] = {k: sum(1 for t in v if (t - joints[0]) % period) if joints else -1
                           for k, v in window.items()}
        spin_until(executor, lambda: "timing_fifo_loop" in diagnostics.get("controller", {}),
                   5.0, 0.05)
        out["controller_diagnostics"] = diagnostics.get("controller", {})
        out["loop_kernel"] = out["controller_diagnostics"].get("loop_kernel")
        # the rig dies: the bridge's heartbeat watch zeroes and disables the valve
        procs["virtual_rig"].signal(signal.SIGKILL)
        killed = time.monotonic()
        out["rig_exit"] = procs["virtual_rig"].stop(timeout=10.0)
        out["heartbeat_trip"] = spin_until(executor, lambda: "heartbeat" in diagnostics.get(
            "can_bridge", {}).get("message", ""), 10.0, 0.05)
        out["bridge_message"] = diagnostics.get("can_bridge", {}).get("message", "")
        zero = [t for t, data in rpdo if t >= killed and data == "01000000"]
        out["zeroed_after_s"] = zero[0] - killed if zero else None
        out["last_rpdo"] = rpdo[-1][1] if rpdo else None
        out["controller_after"] = spin_until(executor, lambda: diagnostics.get(
            "controller", {}).get("state") == "FAULT", 10.0, 0.05) and \
            diagnostics["controller"]["fault_cause"]
        out["exit"] = procs["rig_controller"].stop()
    print(json.dumps(out))


if __name__ == "__main__":
    sys.exit(main())

"""``make demo-can``: virtual_rig + can_bridge + controller + recorder over a CAN bus.

The processes share a python-can ``udp_multicast`` bus. Multicast must not
leave the machine, so the demo runs in a network namespace of its own
(``unshare -n``, loopback up, a multicast route on lo): :func:`in_netns`
re-executes the command there when it is not there yet. ROS traffic stays
on loopback inside the same namespace.

The controller runs the paper's tanh step at poles −250 (autostart) with the
predictor over one sample (``delay_samples`` 1): a sample taken at SYNC comes
back as a set-point about one period later (bridge, DDS, controller, bridge),
and the continuous law is unstable with that delay (sample-rate issue). The
bridge is configured and activated at start (autostart); the bag is read
back for the tracking metrics, printed beside the plant_sim figure.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

from .processes import NodeProcess, node_group, ros_probe, spin_until

__all__ = ["in_netns", "run_can_demo"]

NETNS_MARK = "EHYDRAULIC_NETNS"
GROUP = "239.74.163.2"


def in_netns(argv: list[str]) -> int | None:
    """Re-run ``argv`` inside a fresh network namespace; None when already inside one."""
    if os.environ.get(NETNS_MARK) == "1":
        return None
    unshare, ip = shutil.which("unshare"), shutil.which("ip") or "/usr/sbin/ip"
    if unshare is None:
        raise RuntimeError("unshare (util-linux) is needed to keep multicast on this machine")
    script = (f"{ip} link set lo up && {ip} route add 224.0.0.0/4 dev lo && "
              f"exec \"$@\"")
    flags = ["-n"] if os.geteuid() == 0 else ["-r", "-n"]
    env = dict(os.environ, **{NETNS_MARK: "1"})
    return subprocess.call([unshare, *flags, "sh", "-c", script, "sh", *argv], env=env)


def run_can_demo(out_dir: str | os.PathLike = "runs", duration: float = 0.8,
                 delay_samples: int = 1, rate: float = 1000.0, structure: str = "pid",
                 log=print) -> dict[str, object]:
    """Run the chain for ``duration`` s of the step; return the metrics (inside the netns)."""
    from diagnostic_msgs.msg import DiagnosticArray

    from .analysis import load_run, segment_metrics
    from .rig import default_rig

    domain = int(os.environ.get("ROS_DOMAIN_ID", 100 + os.getpid() % 100))
    # Four Python processes at 1 kHz on a small machine: the EventsExecutor keeps the
    # controller and the bridge answering every SYNC (the recorder keeps its own).
    os.environ.setdefault("EHYDRAULIC_EXECUTOR", "events")
    stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime())
    out = Path(out_dir).resolve()
    out.mkdir(parents=True, exist_ok=True)
    logs = out / f"demo-can-{stamp}-logs"
    bag = out / f"demo-can-{stamp}.mcap"
    bus = ["-p", "interface:=udp_multicast", "-p", f"channel:={GROUP}", "-p",
           f"control_rate_hz:={rate!r}"]
    with ros_probe(domain, "can_demo") as (node, executor), node_group() as procs:
        seen: list[int] = []  # the controller's cycle count, from its 1 Hz diagnostics
        rig_up: list[int] = []  # the virtual rig reports once its devices are on the bus
        bridge_status: list[str] = [""]  # the bridge's last /diagnostics message

        def on_diagnostics(msg: DiagnosticArray) -> None:
            for s in msg.status:
                if s.name == "virtual_rig":
                    rig_up.append(1)
                if s.name == "can_bridge":
                    bridge_status[:] = [s.message]
                if s.name == "controller":
                    values = {kv.key: kv.value for kv in s.values}
                    if int(values.get("cycles", "0")) > 0:
                        seen.append(1)

        node.create_subscription(DiagnosticArray, "/diagnostics", on_diagnostics, 10)
        # the controller's status carries x_d, x_p, i_v, F_p: enough for the metrics, and a
        # quarter of the 1 kHz traffic of recording every topic
        procs["recorder"] = NodeProcess(
            "recorder", "--ros-args", "-p", f"output:={bag}", "-p",
            "topics:=[/controller/status, /diagnostics, /parameter_events, /rosout]",
            domain=domain, log_dir=logs)
        procs["virtual_rig"] = NodeProcess("virtual_rig", "--ros-args", *bus,
                                           domain=domain, log_dir=logs)
        procs["controller"] = NodeProcess(
            "controller", "--ros-args", "-p", "autostart:=true", "-p",
            f"delay_samples:={delay_samples}", "-p", f"structure:={structure}",
            "-p", f"control_rate_hz:={rate!r}",
            domain=domain, log_dir=logs)
        spin_until(executor, lambda: (
            node.count_subscribers("/ehydraulic/joint_states") >= 1  # the controller
            and node.count_subscribers("/controller/status") >= 1  # the recorder
            and node.count_publishers("/ehydraulic/servovalve_current") >= 1), 60.0, 0.05)
        spin_until(executor, lambda: bool(rig_up), 60.0, 0.05)  # numba may be compiling
        procs["can_bridge"] = NodeProcess("can_bridge", "--ros-args", *bus, "-p",
                                          "autostart:=true", domain=domain, log_dir=logs)
        def started() -> bool:
            for name, p in procs.items():
                if not p.running():
                    raise RuntimeError(f"{name} exited:\n{p.log()}")
            return bool(seen)

        if not spin_until(executor, started, 60.0, 0.05):
            raise RuntimeError(f"the controller got no measurement within 60 s; logs in {logs}")
        time.sleep(duration)  # this process stays off the 1 kHz path
        spin_until(executor, lambda: False, 2.0, 0.05)  # one more bridge diagnostic
        codes = {}
        for name in ("can_bridge", "controller", "virtual_rig", "recorder"):
            if name == "recorder":
                time.sleep(0.3)
            codes[name] = procs[name].stop()
    run = load_run(bag)
    t = run.status_t
    (t0, t1, m), = segment_metrics(run, [float(t[0]), float(t[-1]) + 1e-9],
                                   i_rated=default_rig().i_rated)
    result = {"bag": str(bag), "exit_codes": codes, "samples": len(t),
              "max_abs_error_mm": m.max_abs_error * 1e3, "rms_error_mm": m.rms_error * 1e3,
              "saturated_share": m.saturated_share, "duration_s": t1 - t0,
              "delay_samples": delay_samples, "rate_hz": rate, "structure": structure,
              "bridge": bridge_status[0]}
    log(f"CAN demo: virtual_rig + can_bridge (udp_multicast {GROUP}, in its own network "
        f"namespace, SYNC {rate:g} Hz) + controller ({structure}, delay_samples "
        f"{delay_samples}) + recorder")
    log(f"  {len(t)} samples over {t1 - t0:.2f} s; max|e| = {m.max_abs_error * 1e3:.3f} mm, "
        f"RMS e = {m.rms_error * 1e3:.3f} mm")
    log(f"  bridge: {bridge_status[0]}; exit codes {codes}; bag {bag}")
    return result


def main(argv: list[str] | None = None) -> int:
    """``python -m ehydraulic_control.can_demo [--json] [--delay N]``."""
    argv = list(sys.argv[1:] if argv is None else argv)
    code = in_netns([sys.executable, "-m", "ehydraulic_control.can_demo", *argv])
    if code is not None:
        return code
    delay = int(argv[argv.index("--delay") + 1]) if "--delay" in argv else 1
    rate = float(argv[argv.index("--rate") + 1]) if "--rate" in argv else 1000.0
    structure = argv[argv.index("--structure") + 1] if "--structure" in argv else "pid"
    out_dir = argv[argv.index("--out-dir") + 1] if "--out-dir" in argv else "runs"
    result = run_can_demo(out_dir, delay_samples=delay, rate=rate, structure=structure,
                          log=(lambda *a: print(*a, file=sys.stderr)) if "--json" in argv
                          else print)
    if "--json" in argv:
        print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())

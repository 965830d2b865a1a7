"""The README's quick start, timed: realtime plant_sim + controller with the shipped files; JSON.

Each run starts the nodes as a user does (``plant_sim -p fifo_priority:=40``,
``controller --ros-args --params-file config/controller.yaml``, ``recorder``), calls
``~/enable`` and ``~/start`` and follows /controller/status for ``--seconds`` of
RUN (kept as bytes and decoded after the run, so that the probe adds little load):
the trips with their causes, max |e| and RMS e, the delay the controller measured
and the late commands plant_sim counted. Beside it, the offline loop of the same law
with the same delay (one sample: each command from the next period boundary, as
plant_sim applies it; the offline runner is what a lockstep run equals sample for
sample, test_lockstep.py, where the delay is 0); the ratio is the realtime run's
max |e| (tanh step) or RMS e (sine) over it.

    .venv/bin/python benchmarks/quick_start.py [--seconds 30] [--runs 10] [--replays]
        [--fifo-priority P] [--busy N] [--set NAME:=VALUE ...] [--tune NAME:=VALUE ...]

``--busy 2`` adds two processes that spin on both cores; ``--fifo-priority 0`` runs the
two loop processes at the ordinary policy, the baseline of the nodes' SCHED_FIFO.
``--set structure:=io_linearizing``: a controller parameter over the file's, on the node
(``-p``) and offline alike (the law after commissioning, as ``ros2 param set`` makes it).
``--tune pid.p:=0.5``: a live set halfway through RUN (``/controller/set_parameters``,
what ``ros2 param set`` calls): whether it was taken, how long the node took to answer,
and whether the run tripped after it (the offline run has no such change).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

from ehydraulic_control.core.defaults import LOOP_FIFO_PRIORITY
from ehydraulic_control.tools.processes import NodeProcess, node_group, ros_probe, spin_until

CONFIG = Path(__file__).resolve().parents[1] / "config" / "controller.yaml"
REFERENCES = ("tanh_step", "sine")


def overrides(pairs: list[str]) -> dict[str, object]:
    """``NAME:=VALUE`` pairs as a params file would hold them (VALUE read as YAML)."""
    out = {}
    for pair in pairs:
        name, sep, value = pair.partition(":=")
        if not sep:
            raise SystemExit(f"quick_start: --set {pair!r}: write NAME:=VALUE")
        out[name] = yaml.safe_load(value)
    return out


def shipped_settings(reference: str, extra: dict[str, object] | None = None):
    """The settings config/controller.yaml gives the node (its defaults for the rest),
    with ``extra`` over them."""
    from ehydraulic_control.controller.parameters import settings_from_values
    from ehydraulic_control.core.rig import default_rig

    rig = default_rig()
    values = yaml.safe_load(CONFIG.read_text())["controller"]["ros__parameters"]
    return rig, settings_from_values(values | (extra or {}) | {"reference.type": reference},
                                     rig)


def offline(reference: str, seconds: float, extra: dict[str, object] | None = None
            ) -> dict[str, float]:
    """The same law on the offline loop with one sample of delay (following it, as the
    node does on topics, where the settings say so)."""
    from ehydraulic_control.controller.checks import following
    from ehydraulic_sim.runner import run_closed_loop

    rig, settings = shipped_settings(reference, extra)
    law, on_applied = following(rig, settings)
    result = run_closed_loop(law, settings.reference.build(0.0), rig,
                             duration=seconds, control_rate=settings.control_rate,
                             command_delay=1, on_applied=on_applied)
    e = result.error
    return {"max_e_mm": float(np.max(np.abs(e)) * 1e3),
            "rms_e_mm": float(np.sqrt(np.mean(e ** 2)) * 1e3)}


def set_live(node, executor, values: dict[str, object]) -> dict[str, object]:
    """/controller/set_parameters with ``values`` now: taken or why not, and how long the
    node took to answer [s] (its executor runs the checks meanwhile)."""
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter

    client = node.create_client(SetParameters, "/controller/set_parameters")
    if not client.wait_for_service(timeout_sec=5.0):
        return {"error": "no /controller/set_parameters"}
    request = SetParameters.Request(parameters=[
        Parameter(k, value=v).to_parameter_msg() for k, v in values.items()])
    t0 = time.monotonic()
    future = client.call_async(request)
    if not spin_until(executor, future.done, 10.0):
        return {"error": "no answer within 10 s"}
    results = future.result().results
    return {"successful": all(r.successful for r in results),
            "reason": "; ".join(r.reason for r in results if r.reason),
            "answer_s": round(time.monotonic() - t0, 3)}


def one_run(reference: str, seconds: float, domain: int, logs: Path,
            replays: bool = False, fifo: int | None = None,
            extra: dict[str, object] | None = None,
            tune: dict[str, object] | None = None) -> dict[str, object]:
    """One run; the probe reads /diagnostics (1 Hz) and the services' answers only, and
    the status comes from the bag afterwards: a user's quick start has no 1 kHz reader
    beside the recorder, and one in rclpy costs a third of a core on a machine the
    three nodes already nearly fill."""
    from diagnostic_msgs.msg import DiagnosticArray
    from std_srvs.srv import Trigger

    from ehydraulic_control.data.topics import APPLIED_TOPIC
    from ehydraulic_control.ros.recorder_node import DEFAULT_TOPICS

    bag = logs / f"run-{domain}-{time.time_ns()}.mcap"
    with ros_probe(domain, "quick_start_probe") as (node, executor), node_group() as procs:
        diag: dict[str, dict[str, str]] = {}
        node.create_subscription(DiagnosticArray, "/diagnostics", lambda m: diag.update(
            {s.name: {kv.key: kv.value for kv in s.values} for s in m.status}), 50)
        # --replays: the delay reports too, named, so that each run's delays can be
        # replayed offline; a fifth 1 kHz stream the README's quick start does not record
        topics = json.dumps([*DEFAULT_TOPICS, *([APPLIED_TOPIC] if replays else [])])
        procs["recorder"] = NodeProcess("recorder", "--ros-args", "-p", f"output:={bag}",
                                        "-p", f"topics:={topics}", domain=domain, log_dir=logs)
        # fifo None: as the README's quick start starts them (plant_sim -p fifo_priority:=40,
        # the controller's from config/controller.yaml)
        priority = () if fifo is None else ("-p", f"fifo_priority:={fifo}")
        procs["plant_sim"] = NodeProcess(
            "plant_sim", "--ros-args", "-p", f"fifo_priority:={LOOP_FIFO_PRIORITY}", *priority,
            domain=domain, log_dir=logs)
        procs["controller"] = NodeProcess(
            "controller", "--ros-args", "--params-file", str(CONFIG), "-p",
            f"reference.type:={reference}", *priority,
            *(a for k, v in (extra or {}).items() for a in ("-p", f"{k}:={json.dumps(v)}")),
            domain=domain, log_dir=logs)
        clients = {name: node.create_client(Trigger, f"/controller/{name}")
                   for name in ("enable", "start")}

        def state() -> str:
            return diag.get("controller", {}).get("state", "")

        def recorded(topic: str) -> bool:  # the recorder's reader matched: from its start
            return diag.get("recorder", {}).get(f"matched {topic}", "0") not in ("", "0")

        ok = spin_until(executor, lambda: all(c.service_is_ready() for c in clients.values())
                        and diag.get("controller", {}).get("delay_reports", "0") != "0"
                        and recorded("/controller/status"), 60.0)
        if not ok:
            return {"error": "the nodes did not come up", "log": procs["controller"].log()}
        messages: dict[str, str] = {}
        for name in ("enable", "start"):
            for _ in range(3):  # an answer a loaded DDS drops
                future = clients[name].call_async(Trigger.Request())
                if spin_until(executor, future.done, 5.0):
                    messages[name] = future.result().message
                    break
            if not (future.done() and future.result().success):
                spin_until(executor, lambda: False, 1.5)  # the next diagnostics
                return {"error": f"{name} refused", "messages": messages,
                        "controller": diag.get("controller", {})}
        tuned: dict[str, object] = {}
        if tune:  # a live set halfway through RUN, as `ros2 param set` makes it
            spin_until(executor, lambda: state() == "FAULT", seconds / 2, 0.05)
            tuned = set_live(node, executor, tune)
            spin_until(executor, lambda: state() == "FAULT", seconds / 2, 0.05)
        else:
            spin_until(executor, lambda: state() == "FAULT", seconds, 0.05)
        controller, plant = dict(diag.get("controller", {})), dict(diag.get("plant_sim", {}))
    # the nodes are stopped (the recorder closed the bag): the run from its status
    from ehydraulic_control.controller.supervisor import FAULT_CAUSES
    from ehydraulic_control.data.bag import read_messages

    status = [dict(zip(m.message.name, m.message.position, strict=False))
              for m in read_messages(bag, ["/controller/status"])]
    start = next((k for k, s in enumerate(status) if int(s["state"]) == 2), None)
    if start is None:
        return {"error": "no RUN in the bag", "messages": messages, "controller": controller}
    run = status[start:start + round(seconds * shipped_settings(reference, extra)[1]
                                     .control_rate)]
    trip = next((k for k, s in enumerate(run) if int(s["state"]) == 3), None)
    if trip is not None:
        run = run[:trip + 1]
    e = np.array([s["e"] for s in run if not math.isnan(s.get("e", math.nan))])
    return {
        **({"tuned": tuned} if tune else {}),
        "tripped": trip is not None,
        "cause": FAULT_CAUSES[int(run[-1]["cause"])] if trip is not None else "none",
        "cycles": len(run), "max_e_mm": float(np.max(np.abs(e)) * 1e3),
        "rms_e_mm": float(np.sqrt(np.mean(e ** 2)) * 1e3),
        "delay_p50": controller.get("delay_p50"), "delay_p99": controller.get("delay_p99"),
        "delay_max": controller.get("delay_max"),
        "law_delay": controller.get("delay_samples"),
        "delay_moves": controller.get("delay_moves"),
        "late_commands": int(plant.get("late_commands", -1)),
        "polled_commands": int(plant.get("polled_commands", -1)),
        "plant_steps": int(plant.get("steps", -1)),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=30.0)
    parser.add_argument("--runs", type=int, default=10)
    parser.add_argument("--references", nargs="*", default=list(REFERENCES),
                        choices=REFERENCES)
    parser.add_argument("--domain", type=int, default=170 + os.getpid() % 30)
    parser.add_argument("--replays", action="store_true",
                        help="record /ehydraulic/servovalve_applied too (offline replays)")
    parser.add_argument("--fifo-priority", type=int, default=None, metavar="P",
                        help="plant_sim's and the controller's fifo_priority (default: "
                             "the quick start's, 40; 0 = the ordinary policy)")
    parser.add_argument("--busy", type=int, default=0, metavar="N",
                        help="N processes beside the run that spin on the cores")
    parser.add_argument("--set", action="append", default=[], metavar="NAME:=VALUE",
                        help="a controller parameter over config/controller.yaml's")
    parser.add_argument("--tune", action="append", default=[], metavar="NAME:=VALUE",
                        help="a controller parameter set live halfway through RUN")
    args = parser.parse_args()
    extra = overrides(args.set)
    tune = overrides(args.tune)
    logs = Path(tempfile.mkdtemp(prefix="ehydraulic-quickstart-"))
    out: dict[str, object] = {"machine": platform.platform(), "cpus": os.cpu_count(),
                              "seconds": args.seconds, "runs": args.runs,
                              "config": "config/controller.yaml",
                              "fifo_priority": args.fifo_priority, "busy": args.busy,
                              "set": extra, "tune": tune,
                              "references": {}}
    for reference in args.references:
        base = offline(reference, args.seconds, extra)
        key = "max_e_mm" if reference == "tanh_step" else "rms_e_mm"
        runs = []
        for i in range(args.runs):
            t0 = time.monotonic()
            spinners = [subprocess.Popen([sys.executable, "-c", "while True: pass"])
                        for _ in range(args.busy)]
            try:
                r = one_run(reference, args.seconds, args.domain, logs, args.replays,
                            args.fifo_priority, extra, tune)
            finally:
                for p in spinners:
                    p.kill()
                    p.wait()
            r["wall_s"] = round(time.monotonic() - t0, 1)
            if key in r:
                r["ratio"] = r[key] / base[key]
            runs.append(r)
            print(f"{reference} run {i + 1}: {json.dumps(r)}", file=sys.stderr, flush=True)
        ratios = [r["ratio"] for r in runs if "ratio" in r]
        out["references"][reference] = {
            "offline_one_sample_delay": base, "metric": key, "runs": runs,
            "trips": sum(bool(r.get("tripped")) for r in runs),
            "failed_to_start": sum("error" in r for r in runs),
            "ratio_min": min(ratios, default=math.nan),
            "ratio_max": max(ratios, default=math.nan)}
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()

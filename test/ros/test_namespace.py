"""A rig under a namespace: ``--ros-args -r __ns:=/ch1`` moves plant_sim, the controller
and the recorder to /ch1/ehydraulic/* and /ch1/controller/*; the loop closes there, the
bag holds those names, and nothing is left on the root's topics."""

from __future__ import annotations

from diagnostic_msgs.msg import DiagnosticArray

from ehydraulic_control.data.bag import read_messages
from ehydraulic_control.data.topics import (
    JOINT_STATES_TOPIC,
    PRESSURES_TOPIC,
    SERVOVALVE_TOPIC,
    STATUS_TOPIC,
    absolute,
)
from ehydraulic_control.tools.processes import spin_until

NS = ("-r", "__ns:=/ch1")
ROOT_NAMES = (JOINT_STATES_TOPIC, PRESSURES_TOPIC, SERVOVALVE_TOPIC, STATUS_TOPIC)


def test_a_rig_under_a_namespace_closes_its_loop_there(ros, launch, tmp_path):
    node, executor = ros
    reports: dict[str, dict[str, str]] = {}
    node.create_subscription(DiagnosticArray, "/diagnostics", lambda m: reports.update(
        {s.name: {kv.key: kv.value for kv in s.values} for s in m.status}), 50)
    bag = tmp_path / "ch1.mcap"
    # in lockstep (each command answers its own sample, /clock the time): the loop holds
    # on a loaded machine, where a realtime one on topics may trip on its delay, which
    # is not what this test is about
    procs = {"plant_sim": launch("plant_sim", "--ros-args", *NS, "-p", "mode:=lockstep"),
             "controller": launch("controller", "--ros-args", *NS, "-p", "autostart:=true",
                                  "-p", "reference.type:=hold", "-p", "use_sim_time:=true",
                                  "-p", "delay_samples:=0"),
             "recorder": launch("recorder", "--ros-args", *NS, "-p", f"output:={bag}")}

    def cycling() -> bool:
        for name, proc in procs.items():
            if not proc.running():
                raise AssertionError(f"{name} ended: {proc.log()}")
        return int(reports.get("controller", {}).get("cycles", "0")) > 200

    # and the recorder's readers matched to the controller's writers (its diagnostics
    # say so): a loaded machine's discovery takes longer than the first cycles
    def matched() -> bool:
        recorder = reports.get("recorder", {})
        return all(recorder.get(f"matched /ch1/{t}", "0") not in ("", "0")
                   for t in ("controller/status", "ehydraulic/servovalve_current"))

    assert spin_until(executor, lambda: cycling() and matched(), 60.0), (
        reports.get("recorder"), {n: p.log() for n, p in procs.items()})
    cycles = int(reports["controller"]["cycles"])
    assert spin_until(executor, lambda: int(reports["controller"]["cycles"]) > cycles + 200,
                      30.0)
    names = dict(node.get_topic_names_and_types())
    for root in ROOT_NAMES:
        moved = absolute(root.lstrip("/"), "/ch1")
        assert moved in names, (moved, sorted(names))
        assert root not in names, (root, sorted(names))
    # each side on its own: plant_sim publishes the samples the controller reads, and
    # the controller the currents plant_sim reads (the graph names a node's endpoints
    # once discovery has reached it: a loaded machine takes its time)
    def endpoints(query, name: str) -> set[str]:
        try:
            return {t for t, _ in query(name, "/ch1")}
        except Exception:  # not in this probe's graph yet
            return set()

    wanted = [
        (node.get_publisher_names_and_types_by_node, "plant_sim",
         {"/ch1/ehydraulic/joint_states", "/ch1/ehydraulic/pressures",
          "/ch1/ehydraulic/servovalve_applied"}),
        (node.get_subscriber_names_and_types_by_node, "controller",
         {"/ch1/ehydraulic/joint_states", "/ch1/ehydraulic/pressures",
          "/ch1/ehydraulic/servovalve_applied", "/ch1/controller/setpoint"}),
        (node.get_publisher_names_and_types_by_node, "controller",
         {"/ch1/ehydraulic/servovalve_current", "/ch1/controller/status"}),
        (node.get_subscriber_names_and_types_by_node, "plant_sim",  # lockstep: its own
         {"/ch1/ehydraulic/servovalve_current"})]
    assert spin_until(executor, lambda: all(topics <= endpoints(query, name)
                                            for query, name, topics in wanted), 30.0), [
        (name, endpoints(query, name)) for query, name, _ in wanted]
    assert reports["controller"]["state"] == "RUN", reports["controller"]
    for proc in procs.values():
        assert proc.stop() == 0, proc.log()
    recorded = {m.topic for m in read_messages(bag)}
    assert {"/ch1/controller/status", "/ch1/ehydraulic/joint_states",
            "/ch1/ehydraulic/pressures", "/ch1/ehydraulic/servovalve_current"} <= recorded, \
        recorded
    assert not recorded & set(ROOT_NAMES), recorded

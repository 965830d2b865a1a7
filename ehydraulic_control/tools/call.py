"""``ehydraulic call``: a node's std_srvs/Trigger service, as ``ros2 service call`` calls it.

The quick start's ``ros2 service call /controller/enable std_srvs/srv/Trigger`` for a
user with only the venv: ``ehydraulic call /controller enable``. The services are the
controller's (``enable``, ``start``, ``hold``, ``disable``, ``reset``), plant_sim's and
can_bridge's ``reset``.
"""

from __future__ import annotations

import argparse
import sys

from ehydraulic_control.tools.processes import DOMAIN_MAX

__all__ = ["SERVICES", "add_call_command", "run_call"]

#: the Trigger services of the project's nodes
SERVICES = ("enable", "start", "hold", "disable", "reset")


def add_call_command(p: argparse.ArgumentParser) -> None:
    """The options of ``ehydraulic call``."""
    p.add_argument("node", help="the node, e.g. /controller")
    p.add_argument("service", choices=SERVICES, help="the service")
    p.add_argument("--domain", help=f"ROS_DOMAIN_ID, 0..{DOMAIN_MAX} (default: $ROS_DOMAIN_ID)")
    p.add_argument("--timeout", type=float, default=5.0,
                   help="s to wait for the service and for its answer")


def run_call(args: argparse.Namespace) -> int:
    """The command; 0 the node did it, 2 it refused (its reason) or bad input, 1 no such
    service answers."""
    from std_srvs.srv import Trigger

    from ehydraulic_control.tools.processes import domain_id, ros_probe, spin_until

    if not 0.0 < args.timeout <= 600.0:
        raise ValueError(f"--timeout {args.timeout:g} must be > 0 and <= 600 s")
    node_name = args.node if args.node.startswith("/") else "/" + args.node
    name = f"{node_name.rstrip('/')}/{args.service}"
    domain = domain_id(args.domain, "--domain")
    with ros_probe(domain, "ehydraulic_call") as (node, executor):
        client = node.create_client(Trigger, name)
        if not spin_until(executor, client.service_is_ready, args.timeout, 0.05):
            print(f"ehydraulic call: no service {name} answers on ROS_DOMAIN_ID {domain} "
                  f"(waited {args.timeout:g} s; is the node running?)", file=sys.stderr)
            return 1
        future = client.call_async(Trigger.Request())
        if not spin_until(executor, future.done, args.timeout, 0.01):
            raise TimeoutError(f"{name} did not answer in {args.timeout:g} s")
        response = future.result()
    if response.success:
        print(f"{name}: {response.message or 'done'}")
        return 0
    print(f"{name} refused: {response.message}", file=sys.stderr)
    return 2

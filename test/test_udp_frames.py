"""The udp_frames bus and the compiled loop on both sides of it, in a network namespace.

``udp_frames_check.py`` runs inside ``unshare -n`` (multicast stays on this machine):
a frame reaches the other buses and not its sender, ``drop_ids`` drops by id before a
Message is built, a datagram that is no frame is counted, a socket filter passes the
loop's ids only; then the compiled rig cycle (CanBridge + RigCycle) runs the PID and
the valve-aware law against the compiled virtual rig (VirtualDevices with its SYNC
answer compiled), and the valve's EMCY trips the bridge, the kernel's
supervisor and the virtual valve. Counts, never timings, are asserted.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent


@pytest.fixture(scope="module")
def seen():
    from ehydraulic_control.tools.can_demo import netns_problem

    if problem := netns_problem():
        pytest.skip(f"no network namespace here: {problem}")
    proc = subprocess.run(
        [sys.executable, "-c", "import sys; from ehydraulic_control.tools.can_demo import "
         "in_netns; sys.exit(in_netns(sys.argv[1:]) or 0)", sys.executable,
         str(HERE / "udp_frames_check.py")], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_frames_reach_the_others_by_id_and_malformed_ones_are_counted(seen):
    bus = seen["bus"]
    assert bus["got"] == [0x282, "010203"]  # 0x181 dropped by id
    assert bus["own"] is False
    # 0x181 dropped by the OS's socket filter: it never reached Python
    assert bus["os_filtered"] and bus["dropped"] == 0
    assert bus["malformed"] == 1 and bus["after"] == 0x700
    assert bus["filtered"] == [0x181, 0x282]  # the OS's socket filter: the loop's ids only


@pytest.mark.parametrize("law", ["chain", "valve_aware"])
def test_the_compiled_cycle_runs_against_the_compiled_virtual_rig(seen, law):
    """The PID, and the valve-aware law (the sampled law in the kernel)."""
    chain = seen[law]
    assert chain["law"] == (0.0 if law == "chain" else 1.0), chain
    assert chain["compiled"] is True
    assert chain["active"] and chain["enabled"] and chain["started"] and chain["ran"]
    assert chain["samples"] > 600 and chain["commands"] == chain["samples"]
    assert chain["answers"] >= chain["samples"] and chain["rpdo"] >= chain["commands"]
    assert chain["wrong_length"] == 0


def test_a_valve_fault_trips_the_bridge_the_kernel_and_the_virtual_valve(seen):
    chain = seen["chain"]
    assert "valve (node 1)" in chain["bridge_fault"]
    assert chain["kernel_state"] == "FAULT" and chain["cause"] == 8  # external
    assert chain["valve_state"] == "FAULT_DISABLED"


def test_a_failed_loop_socket_stops_the_kernel_and_trips_the_bridge_naming_it(seen):
    sock = seen["socket"]
    assert sock["active"] and sock["ran"] and sock["ended"], sock
    assert sock["bus_down"] == 1
    assert sock["bridge_fault"].startswith("the rig cycle stopped: its socket failed "
                                           "(1 bus down"), sock

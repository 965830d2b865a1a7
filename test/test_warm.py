"""The install's warm-up (tools/warm.py, run by ``make venv``) compiles every kernel a
node's first start needs, and says how long each took."""

from __future__ import annotations


def test_the_warm_up_compiles_the_laws_the_rig_cycle_and_the_simulator(capsys):
    from ehydraulic_control.tools import warm

    warm.main()
    line = capsys.readouterr().out.strip()
    assert line.startswith("numba's kernels compiled or loaded: laws: pid "), line
    for piece in ("laws: valve-aware", "the rig cycle's kernel", "virtual_rig's SYNC work"):
        assert piece in line, line

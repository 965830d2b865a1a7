"""The install's warm-up (tools/warm.py, run by ``make venv``) compiles every kernel a
node's first start needs, and says how long each took."""

from __future__ import annotations


def test_the_warm_up_compiles_the_laws_the_rig_cycle_and_the_simulator(capsys):
    from ehydraulic_control.tools import warm

    warm.main()
    line = capsys.readouterr().out.strip().splitlines()[-1]  # (after an emptied cache's)
    assert line.startswith("numba's kernels compiled or loaded: laws: pid "), line
    for piece in ("laws: valve-aware", "the rig cycle's kernel", "virtual_rig's SYNC work"):
        assert piece in line, line


def test_a_cache_filled_from_other_sources_is_emptied_once(tmp_path):
    """numba checks a cached function against its own file only: a kernel keeps the old
    code of the laws it calls when only their files change. The warm-up empties the cache
    when any source differs from those it was filled from, and keeps it otherwise."""
    from ehydraulic_control.tools.warm import STAMP, fresh_cache

    package = tmp_path / "pkg"
    package.mkdir()
    (package / "laws.py").write_text("K = 1\n")
    cache = tmp_path / "cache"
    cache.mkdir()
    (cache / "kernel.nbi").write_text("old")
    assert not fresh_cache(tmp_path / "new", [package])  # nothing in it: nothing emptied
    assert fresh_cache(cache, [package])  # no stamp: filled from who knows what
    assert not (cache / "kernel.nbi").exists() and (cache / STAMP).is_file()
    (cache / "kernel.nbi").write_text("new")
    assert not fresh_cache(cache, [package])  # the same sources: kept
    assert (cache / "kernel.nbi").read_text() == "new"
    (package / "laws.py").write_text("K = 2\n")  # a law's file changed, not the kernel's
    assert fresh_cache(cache, [package])
    assert not (cache / "kernel.nbi").exists()

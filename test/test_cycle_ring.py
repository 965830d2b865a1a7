"""The shared-memory ring of the rig loop's monitoring: every cycle once, in order, or
counted as dropped; the writer never waits; the file never outlives the processes."""

from __future__ import annotations

import os

import numpy as np
import pytest

from ehydraulic_control.controller.cycle_ring import CycleRing


def _cycles(first: int, n: int, width: int = 3):
    stamps = list(range(first, first + n))
    fixed = [(1e-3 * s, 5e6 + s, 4e6 - s, -0.001 * s) for s in stamps]
    values = [tuple(float(s * 10 + j) for j in range(width)) for s in stamps]
    return stamps, fixed, values


@pytest.fixture
def ring(tmp_path):
    writer = CycleRing.create(8, 4, folder=str(tmp_path))
    reader = CycleRing.attach(writer.path)
    yield writer, reader
    reader.release()
    writer.release()


def test_every_cycle_once_in_order_with_its_values(ring):
    writer, reader = ring
    for first, n in ((0, 3), (3, 5), (8, 1)):
        writer.write(*_cycles(first, n)[:2], 7, _cycles(first, n)[2])
        stamps, rows = reader.read()
        reader.taken(len(stamps))
        assert stamps.tolist() == list(range(first, first + n))
        _, fixed, values = _cycles(first, n)
        np.testing.assert_array_equal(rows[:, :4], fixed)
        assert (rows[:, 4] == 7).all() and (rows[:, 5] == 3).all()
        np.testing.assert_array_equal(rows[:, 6:9], values)
    assert reader.read()[0].size == 0  # nothing new: nothing read twice
    writer.write([], [], 7, [])  # an empty hand-over changes nothing
    assert reader.read()[0].size == 0
    assert (writer.written, writer.published, writer.dropped) == (9, 9, 0)


def test_a_reader_behind_skips_the_overwritten_and_counts_them(ring):
    writer, reader = ring
    stamps, fixed, values = _cycles(0, 5)
    writer.write(stamps, fixed, 0, values)
    stamps, fixed, values = _cycles(5, 6)
    writer.write(stamps, fixed, 0, values)  # 11 written into 8 rows: 0..2 are gone
    got, rows = reader.read()
    assert got.tolist() == list(range(3, 11))
    assert rows[0, 0] == pytest.approx(3e-3)
    assert writer.dropped == 3  # the writer sees the reader's count
    reader.taken(len(got))
    assert writer.published + writer.dropped == writer.written


@pytest.mark.parametrize(("taken", "behind", "expect_first"), [
    (5, 15, 12),  # 20 written, the reader at 5: 5..11 overwritten (7 lost)
    (3, 14, 9),   # 17 written, the reader at 3: 3..8 overwritten (6 lost)
    (6, 9, 7),    # 15 written, the reader at 6: only cycle 6 overwritten
])
def test_a_reader_that_had_read_and_then_fell_behind(ring, taken, behind, expect_first):
    writer, reader = ring
    writer.write(*_cycles(0, taken)[:2], 0, _cycles(0, taken)[2])
    got, _ = reader.read()
    reader.taken(len(got))
    writer.write(*_cycles(taken, behind)[:2], 0, _cycles(taken, behind)[2])
    got, rows = reader.read()
    assert got.tolist() == list(range(expect_first, taken + behind))
    assert rows[0, 0] == pytest.approx(1e-3 * expect_first)
    assert writer.dropped == expect_first - taken
    reader.taken(len(got))
    assert writer.published + writer.dropped == writer.written


def test_more_at_once_than_the_ring_holds_keeps_the_newest(ring):
    writer, reader = ring
    writer.write(*_cycles(0, 20)[:2], 0, _cycles(0, 20)[2])
    got, _ = reader.read()
    assert got.tolist() == list(range(12, 20))
    assert writer.dropped == 12 and writer.written == 20


def test_rows_overwritten_while_the_reader_copies_are_dropped(ring, monkeypatch):
    """The writer laps the reader between its look at ``written`` and its copy: what
    was overwritten meanwhile is not handed out as if it were the old cycle."""
    writer, reader = ring
    writer.write(*_cycles(0, 6)[:2], 0, _cycles(0, 6)[2])
    stamps_view = reader.stamps

    class Lapping:
        """The reader's view of the stamps; the writer writes 4 more as it is read."""

        def __getitem__(self, index):
            writer.write(*_cycles(6, 4)[:2], 0, _cycles(6, 4)[2])
            return stamps_view[index]

    monkeypatch.setattr(reader, "stamps", Lapping())
    got, _ = reader.read()
    # 0..5 were wanted; 6..9 overwrote rows 6, 7, 0, 1: cycles 0 and 1 are lost
    assert got.tolist() == [2, 3, 4, 5]
    assert writer.dropped == 2
    monkeypatch.setattr(reader, "stamps", stamps_view)
    assert reader.read()[0].tolist() == [6, 7, 8, 9]


def test_a_lap_longer_than_the_copy_loses_all_of_it(ring, monkeypatch):
    """The writer laps the reader by more than the cycles it is copying: none of them
    is handed out, and the lost count is what was wanted, not the lap."""
    writer, reader = ring
    writer.write(*_cycles(0, 5)[:2], 0, _cycles(0, 5)[2])
    reader.taken(len(reader.read()[0]))
    writer.write(*_cycles(5, 3)[:2], 0, _cycles(5, 3)[2])  # the reader wants 5, 6, 7
    stamps_view = reader.stamps

    class Lapping:
        def __getitem__(self, index):
            writer.write(*_cycles(8, 12)[:2], 0, _cycles(8, 12)[2])  # 8..19
            return stamps_view[index]

    monkeypatch.setattr(reader, "stamps", Lapping())
    got, rows = reader.read()
    assert got.tolist() == [] and rows.shape[0] == 0
    assert writer.dropped == 3
    monkeypatch.setattr(reader, "stamps", stamps_view)
    got, _ = reader.read()  # of 8..19, the ring holds the last 8
    assert got.tolist() == list(range(12, 20)) and writer.dropped == 7


def test_too_many_status_values_are_refused_and_bad_sizes_named(tmp_path):
    writer = CycleRing.create(4, 2, folder=str(tmp_path))
    try:
        with pytest.raises(ValueError, match="3 status values: the ring holds 2"):
            writer.write(*_cycles(0, 1)[:2], 0, _cycles(0, 1)[2])
        assert writer.written == 0
    finally:
        writer.release()
    with pytest.raises(ValueError, match="capacity = 0"):
        CycleRing.create(0, 2, folder=str(tmp_path))


def test_the_file_goes_once_both_have_it_and_the_close_is_seen(tmp_path):
    writer = CycleRing.create(4, 1, folder=str(tmp_path))
    reader = CycleRing.attach(writer.path)
    writer.unlink()
    assert not os.path.exists(writer.path)  # mapped by both, in no folder
    writer.write([5], [(1.0, 2.0, 3.0, 4.0)], 0, [(9.0,)])
    assert reader.read()[0].tolist() == [5]  # still shared
    assert not reader.closed
    writer.close_writer()
    assert reader.closed
    reader.release()
    writer.release()
    assert list(tmp_path.iterdir()) == []


def test_a_reader_exactly_one_full_ring_behind_loses_nothing(ring):
    """The ring holds its capacity: a reader behind by exactly that many cycles still
    gets every one of them (8 written, 0..7 read, none dropped)."""
    writer, reader = ring
    stamps, fixed, values = _cycles(0, 8)
    writer.write(stamps, fixed, 0, values)
    got, _ = reader.read()
    assert got.tolist() == list(range(8))
    assert writer.dropped == 0

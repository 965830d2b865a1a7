"""run_node's choice of DDS transports (ros.io.choose_transports)."""

from ehydraulic_control.ros.io import LOOP_TRANSPORTS, TRANSPORT_ENVIRONMENT, choose_transports


def test_udp_unless_the_environment_chooses():
    environ: dict[str, str] = {"ROS_DOMAIN_ID": "7"}
    choose_transports(environ)
    assert environ == {"ROS_DOMAIN_ID": "7", "FASTDDS_BUILTIN_TRANSPORTS": LOOP_TRANSPORTS}
    for name, value in zip(TRANSPORT_ENVIRONMENT, ("SHM", "/tmp/a.xml", "/tmp/b.xml"),
                           strict=True):
        environ = {name: value}
        choose_transports(environ)
        assert environ == {name: value}, name  # the user's choice stands
    environ = {"FASTDDS_BUILTIN_TRANSPORTS": ""}  # set but empty: no choice made
    choose_transports(environ)
    assert environ == {"FASTDDS_BUILTIN_TRANSPORTS": LOOP_TRANSPORTS}


def test_a_segment_left_empty_by_a_killed_process_is_cleared(tmp_path):
    """Only an empty port or segment older than a minute goes: never a lock file, a
    semaphore, a sized segment, or one that is being made now."""
    from ehydraulic_control.ros.io import STALE_SEGMENT_AGE_S, clear_stale_segments

    sizes = {"fastrtps_port16161": 0, "fastrtps_0123456789abcdef": 0,  # remnants
             "fastrtps_port16163": 52400, "fastrtps_port16163_el": 0,
             "fastrtps_fedcba9876543210_sl": 0, "sem.fastrtps_port16161_mutex": 0,
             "other_program": 0}
    for name, size in sizes.items():
        (tmp_path / name).write_bytes(b"\0" * size)
    made = (tmp_path / "fastrtps_port16161").stat().st_mtime
    assert clear_stale_segments(str(tmp_path), now=made + STALE_SEGMENT_AGE_S / 2) == []
    removed = clear_stale_segments(str(tmp_path), now=made + STALE_SEGMENT_AGE_S + 1)
    assert sorted(removed) == ["fastrtps_0123456789abcdef", "fastrtps_port16161"]
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(set(sizes) - set(removed))
    assert clear_stale_segments(str(tmp_path / "none")) == []  # no such folder: nothing

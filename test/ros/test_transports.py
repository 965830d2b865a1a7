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

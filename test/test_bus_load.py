"""The cycle's frames on the bus: worst-case bits, the packaged devices' load, a refusal."""

from __future__ import annotations

import pytest

from ehydraulic_control.canopen.bus_load import bus_load, check_bus_load, frame_bits
from ehydraulic_control.canopen.devices import ConfigError, default_device_file, load_devices
from ehydraulic_control.canopen.master import BusSettings, CanBridge


def test_worst_case_frame_bits():
    # 8n + 47 + floor((34 + 8n - 1) / 4): the two ends of a classic 11-bit frame
    assert frame_bits(0) == 55
    assert frame_bits(8) == 135
    with pytest.raises(ValueError, match=r"0\.\.8 data bytes"):
        frame_bits(9)


def test_the_packaged_devices_load_a_1_mbit_bus_to_36_percent_at_1_khz():
    devices = load_devices(default_device_file())
    load = bus_load(devices, 1e-3, 1_000_000)
    # SYNC 55, valve TPDO (4 bytes) 95, io TPDO (6 bytes) 115, set-point RPDO (4) 95
    assert [(name, n) for name, n, _ in load.frames] == [
        ("SYNC", 0), ("valve TPDO1", 4), ("io TPDO2", 6), ("valve RPDO1", 4)]
    assert load.bits_per_cycle == 360
    assert load.load == pytest.approx(0.36)
    assert load.ceiling_hz == pytest.approx(2777.8, abs=0.1)


def test_a_cycle_that_cannot_fit_is_refused_with_its_load():
    devices = load_devices(default_device_file())
    assert check_bus_load(devices, 1 / 2500, 1_000_000).load == pytest.approx(0.9)
    with pytest.raises(ConfigError, match=r"would need 180 % of the 1 Mbit/s bus at 5000 Hz "
                                          r"\(360 bits a cycle.*at most 2778 Hz"):
        check_bus_load(devices, 1 / 5000, 1_000_000)
    # the bridge refuses it before it opens anything
    with pytest.raises(ConfigError, match="would need 180 %"):
        CanBridge(devices, BusSettings(interface="virtual", sync_period_s=1 / 5000),
                  lambda sample: None)

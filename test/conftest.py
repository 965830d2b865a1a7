"""Shared fixtures: the default rig."""

import pytest

from ehydraulic_control.rig import RigParameters, default_rig


@pytest.fixture(scope="session")
def rig() -> RigParameters:
    return default_rig()

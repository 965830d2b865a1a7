"""ehydraulic_control: nonlinear position control of an electrohydraulic actuator.

Implements "Cascade Tuning for Nonlinear Position Control of an
Electrohydraulic Actuator": the near input-output linearising position
controller, its equivalent cascade, the tuning rule, and a PID baseline.
The math modules (rig, model, laws, tuning, reference, limits) do not import rclpy.
"""

from importlib.metadata import PackageNotFoundError, version

try:  # package.xml's, as setup.py installed it
    __version__ = version("ehydraulic_control")
except PackageNotFoundError:  # a tree that was never installed
    __version__ = "unknown"

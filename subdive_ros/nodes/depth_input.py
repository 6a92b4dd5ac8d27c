"""
The ``depth_source`` parameters of a node and the unpacking of its sensor messages.

Controller and planner read the vehicle's depth from one of ``depth_sources.SOURCES``;
this declares the parameters that choose and convert it, and turns a ``FluidPressure`` or
``Odometry`` message into the numbers ``DepthSource`` checks (``header.stamp`` is the
reading's time). The conversions and the rules are ``control/depth_sources.py``.
"""

from nav_msgs.msg import Odometry
from sensor_msgs.msg import FluidPressure

from . import interfaces as ifc
from .parameters import declare
from ..control.depth_sources import (DepthSource, FRAME_CONVENTIONS, PressureGauge,
                                     SEA_WATER_DENSITY_KG_M3, SOURCES, STANDARD_ATMOSPHERE_PA,
                                     STANDARD_GRAVITY_MPS2)

SENSOR_TOPICS = {'pressure': (FluidPressure, ifc.PRESSURE_TOPIC),
                 'odometry': (Odometry, ifc.ODOMETRY_TOPIC)}
"""The message type and topic of each stamped source (``depth`` is ``std_msgs/Float64``)."""


def declare_gauge(node):
    """Declare the pressure conversion's parameters (read-only); return the ``PressureGauge``."""
    return PressureGauge(*(declare(node, name, default, text, low, high, read_only=True)
                           for name, default, text, low, high in (
        ('surface_pressure_pa', STANDARD_ATMOSPHERE_PA,
         'Absolute pressure at the surface [Pa] (depth 0)', 0.0, 1e7),
        ('water_density_kg_m3', SEA_WATER_DENSITY_KG_M3, 'Water density rho [kg/m^3]',
         500.0, 2000.0),
        ('gravity_mps2', STANDARD_GRAVITY_MPS2, 'Gravity g [m/s^2]', 1.0, 30.0))))


def declare_depth_source(node, future_tolerance_ns):
    """Declare ``depth_source`` and its conversion (read-only); return the ``DepthSource``."""
    kind = declare(node, 'depth_source', 'depth', 'Where the depth comes from: depth '
                   '(std_msgs/Float64 m), pressure (sensor_msgs/FluidPressure Pa) or odometry '
                   '(nav_msgs/Odometry)', read_only=True,
                   constraints='one of ' + ', '.join(SOURCES))
    gauge = declare_gauge(node)
    convention = declare(node, 'odometry_frame_convention', 'enu', 'Frame of odometry: enu '
                         '(z up, REP-103: depth = -z) or ned (z down: depth = z)',
                         read_only=True, constraints='one of ' + ', '.join(FRAME_CONVENTIONS))
    return DepthSource(kind, gauge, convention, future_tolerance_ns)


def reading_of(source, msg, now_ns):
    """Return ``source``'s ``DepthReading`` of a sensor message (``ReadingRefused``: why not)."""
    stamp_ns = ifc.stamp_to_ns(msg.header.stamp)
    if source.kind == 'pressure':
        return source.pressure(float(msg.fluid_pressure), float(msg.variance), stamp_ns,
                               now_ns)
    return source.odometry(float(msg.pose.pose.position.z), float(msg.pose.covariance[14]),
                           float(msg.twist.twist.linear.z), stamp_ns, now_ns)

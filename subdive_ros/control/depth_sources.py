"""
Depth from the sensors a vehicle has: a pressure gauge, a state estimator's odometry.

Free of rclpy: the nodes unpack a message into numbers and call ``DepthSource``, which
converts, checks and times the reading, and either returns a ``DepthReading`` or raises
``ReadingRefused`` with the reason (nothing changes then). Depths are metres, positive
down; times integer nanoseconds of the node's clock.

- ``depth``: ``std_msgs/Float64``, no stamp: the time of receipt is its time.
- ``pressure``: ``sensor_msgs/FluidPressure``, absolute Pa (``PressureGauge``); its
  ``variance`` [Pa^2], when > 0, gives the reading's noise ``sqrt(variance) / (rho g)``.
- ``odometry``: ``nav_msgs/Odometry``, depth ``-z`` in ENU (REP-103, z up), ``z`` in NED;
  ``pose.covariance[14]`` [m^2], when > 0, the noise; the rate from ``twist.linear.z``
  (a level vehicle: its axes are the world's).
"""

from dataclasses import dataclass, replace
import math

from .control_loop import MAX_DEPTH_M, MIN_DEPTH_M

SOURCES = ('depth', 'pressure', 'odometry')
FRAME_CONVENTIONS = ('enu', 'ned')
STANDARD_ATMOSPHERE_PA = 101325.0
"""Default surface pressure [Pa]: the standard atmosphere at sea level."""
SEA_WATER_DENSITY_KG_M3 = 1025.0
"""Default water density [kg/m^3]: sea water (fresh water is 1000)."""
STANDARD_GRAVITY_MPS2 = 9.80665
"""Default gravity [m/s^2]: standard gravity."""


class ReadingRefused(ValueError):
    """A sensor reading the controller must not use; the message says why."""


@dataclass(frozen=True)
class DepthReading:
    """
    A checked reading: ``depth_m`` at ``stamp_ns``.

    ``noise_std_m`` the sensor's own std [m] (``None``: not given, use the filter's);
    ``velocity_mps`` the depth rate [m/s, positive down] when the sensor gives it.
    """

    depth_m: float
    stamp_ns: int
    noise_std_m: float = None
    velocity_mps: float = None


@dataclass(frozen=True)
class PressureGauge:
    """
    Absolute pressure [Pa] to depth [m] in still water: ``p = p_surface + rho g depth``.

    Depth is ``(p - surface_pressure_pa) / (water_density_kg_m3 * gravity_mps2)``.
    ``zero_depth`` takes the last reading as the surface (an indoor pool, a gauge's offset).
    """

    surface_pressure_pa: float = STANDARD_ATMOSPHERE_PA
    water_density_kg_m3: float = SEA_WATER_DENSITY_KG_M3
    gravity_mps2: float = STANDARD_GRAVITY_MPS2

    def __post_init__(self):
        """Refuse a gauge that cannot convert: each number finite, pressure >= 0, rho g > 0."""
        for name in ('surface_pressure_pa', 'water_density_kg_m3', 'gravity_mps2'):
            value = getattr(self, name)
            if not (isinstance(value, float) and math.isfinite(value) and value >= 0.0):
                raise ValueError(f'{name} must be a finite number >= 0, got {value!r}')
        if not self.water_density_kg_m3 * self.gravity_mps2 > 0.0:
            raise ValueError('water_density_kg_m3 and gravity_mps2 must be > 0')

    @property
    def pa_per_m(self):
        """Return ``rho g`` [Pa/m]: the pressure of one metre of water."""
        return self.water_density_kg_m3 * self.gravity_mps2

    def depth_m(self, pressure_pa):
        """Return the depth [m] at absolute pressure ``pressure_pa`` [Pa]."""
        return (pressure_pa - self.surface_pressure_pa) / self.pa_per_m

    def pressure_pa(self, depth_m):
        """Return the absolute pressure [Pa] at ``depth_m`` [m]."""
        return self.surface_pressure_pa + self.pa_per_m * depth_m

    def variance_pa2(self, noise_std_m):
        """Return the pressure variance [Pa^2] of a depth noise std [m]."""
        return (self.pa_per_m * noise_std_m) ** 2


class DepthSource:
    """
    One vehicle's depth sensor: convert, check and time each reading.

    ``kind`` one of ``SOURCES``; ``gauge`` the ``PressureGauge`` (``pressure``);
    ``convention`` one of ``FRAME_CONVENTIONS`` (``odometry``); ``future_tolerance_ns``
    how far ahead of the node's clock a stamp may be (one control period). ``refused``
    counts the refusals by rule: ``value`` (not a usable number), ``older`` (not newer
    than the last reading), ``future``.

    A stamped reading is the sensor's value at its ``header.stamp``, and its age is judged
    from the stamp. One as old as the last or older (the same reading again, a replayed
    bag) or stamped beyond the tolerance (a sensor with another clock) is refused. In
    lockstep the plant stamps a reading at the tick it publishes before that tick's clock,
    one period ahead of the receiver's clock, which the tolerance allows. The clock going
    back (a restarted simulation) forgets the last stamp.
    """

    def __init__(self, kind='depth', gauge=PressureGauge(), convention='enu',
                 future_tolerance_ns=100_000_000):
        if kind not in SOURCES:
            raise ValueError(f'depth_source must be one of {", ".join(SOURCES)}, got {kind!r}')
        if convention not in FRAME_CONVENTIONS:
            raise ValueError('odometry_frame_convention must be one of '
                             f'{", ".join(FRAME_CONVENTIONS)}, got {convention!r}')
        self.kind, self.gauge, self.convention = kind, gauge, convention
        self.future_tolerance_ns = future_tolerance_ns
        self.refused = {'value': 0, 'older': 0, 'future': 0}
        self.last_refusal = ''
        self.last = None
        self.last_pressure_pa = None
        self._last_now_ns = None

    def pressure(self, pressure_pa, variance_pa2, stamp_ns, now_ns):
        """Return the ``DepthReading`` of an absolute pressure [Pa] stamped ``stamp_ns``."""
        if not (isinstance(pressure_pa, float) and math.isfinite(pressure_pa)
                and pressure_pa >= 0.0):
            self._refuse('value', f'pressure {pressure_pa!r} Pa refused: not a finite '
                                  'absolute pressure >= 0')
        depth_m = self._checked_depth(self.gauge.depth_m(pressure_pa),
                                      f'pressure {pressure_pa:g} Pa')
        noise_m = (math.sqrt(variance_pa2) / self.gauge.pa_per_m
                   if _given(variance_pa2) else None)
        reading = self._admit(DepthReading(depth_m, stamp_ns, noise_m), now_ns)
        self.last_pressure_pa = pressure_pa
        return reading

    def odometry(self, z_m, z_variance_m2, velocity_z_mps, stamp_ns, now_ns):
        """Return the ``DepthReading`` of an odometry position z [m] and its rate [m/s]."""
        if not (isinstance(z_m, float) and math.isfinite(z_m)):
            self._refuse('value', f'odometry z {z_m!r} m refused: not a finite position')
        sign = -1.0 if self.convention == 'enu' else 1.0
        depth_m = self._checked_depth(sign * z_m, f'odometry z {z_m:g} m ({self.convention})')
        velocity = sign * velocity_z_mps if math.isfinite(velocity_z_mps) else None
        noise_m = math.sqrt(z_variance_m2) if _given(z_variance_m2) else None
        return self._admit(DepthReading(depth_m, stamp_ns, noise_m, velocity), now_ns)

    def zero_depth(self):
        """
        Take the last pressure reading as the surface; return what was done, as text.

        Raises ``ReadingRefused`` (nothing changed) when the source is not ``pressure`` or
        no reading has been taken yet.
        """
        if self.kind != 'pressure':
            raise ReadingRefused(f'depth_source is {self.kind!r}: only a pressure source '
                                 'can be zeroed')
        if self.last_pressure_pa is None:
            raise ReadingRefused('no pressure reading taken yet: nothing to zero on')
        old = self.gauge.surface_pressure_pa
        self.gauge = replace(self.gauge, surface_pressure_pa=self.last_pressure_pa)
        return (f'surface pressure set to {self.last_pressure_pa:.6g} Pa (was {old:.6g} Pa): '
                'the last reading is now depth 0 m')

    def _checked_depth(self, depth_m, what):
        """Return ``depth_m`` if it is a depth a vehicle can be at, else refuse it."""
        if not MIN_DEPTH_M <= depth_m <= MAX_DEPTH_M:
            self._refuse('value', f'{what} refused: depth {depth_m:.6g} m is outside '
                                  f'[{MIN_DEPTH_M:g}, {MAX_DEPTH_M:g}] m')
        return depth_m

    def _admit(self, reading, now_ns):
        """Return ``reading`` if its stamp is after the last one and not in the future."""
        if self._last_now_ns is not None and now_ns < self._last_now_ns:
            self.last = None  # the clock went back: the old stamps are on a timeline gone
        self._last_now_ns = now_ns
        if self.last is not None and reading.stamp_ns <= self.last.stamp_ns:
            self._refuse('older', f'reading stamped t={reading.stamp_ns * 1e-9:.3f} s refused: '
                                  'not newer than the last one, '
                                  f't={self.last.stamp_ns * 1e-9:.3f} s')
        if reading.stamp_ns > now_ns + self.future_tolerance_ns:
            self._refuse('future', f'reading stamped t={reading.stamp_ns * 1e-9:.3f} s refused: '
                                   f'in the future (now t={now_ns * 1e-9:.3f} s)')
        self.last = reading
        return reading

    def _refuse(self, rule, reason):
        """Count a refusal under ``rule`` and raise it."""
        self.refused[rule] += 1
        self.last_refusal = reason
        raise ReadingRefused(reason)

    def status(self):
        """Return the source's figures for ``/diagnostics``."""
        values = {'depth_source': self.kind, 'refused_values': self.refused['value'],
                  'refused_older': self.refused['older'],
                  'refused_future': self.refused['future'],
                  'last_reading_refusal': self.last_refusal,
                  'last_depth_m': '' if self.last is None else self.last.depth_m}
        if self.kind == 'pressure':
            values['surface_pressure_pa'] = self.gauge.surface_pressure_pa
        return values


def _given(variance):
    """Return whether a message's variance is given: finite and > 0 (0 means unknown)."""
    return isinstance(variance, float) and math.isfinite(variance) and variance > 0.0

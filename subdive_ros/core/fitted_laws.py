"""
Power laws ``t_f(h0)`` and ``k(h0)`` fitted to direct-search results (paper, section 5).

The search is exact but costs milliseconds; the laws give ``t_f`` and ``k`` at once for
a start at rest and the surface as target. A law is only an approximation of the search:
``plan_with_laws`` therefore checks the profile exactly and, where the law's ``t_f`` is a
little too short for the limit, lengthens it at the same shape until the check passes.
The coefficients live in ``config/fitted_laws.yaml``, written by ``subdive fit``.
"""

from dataclasses import dataclass
from pathlib import Path
import sys

import numpy as np
import yaml

from .model import DepthModel
from .search import ManeuverRequest, search_exponential, stretch_until_admissible

PAPER_FIT_DEPTHS_M = tuple(float(h) for h in range(100, 1001, 100))
LAWS_FILE_NAME = 'fitted_laws.yaml'


@dataclass(frozen=True)
class PowerLaw:
    """``value = coefficient * depth_m ** exponent``."""

    coefficient: float
    exponent: float

    def __call__(self, depth_m):
        """Evaluate the law at ``depth_m`` [m]."""
        return self.coefficient * np.asarray(depth_m, dtype=float) ** self.exponent

    @classmethod
    def fit(cls, depths_m, values):
        """Least-squares fit in log-log coordinates (equal weight to relative errors)."""
        exponent, log_coefficient = np.polyfit(np.log(depths_m), np.log(values), 1)
        return cls(float(np.exp(log_coefficient)), float(exponent))


@dataclass(frozen=True)
class FittedLaws:
    """
    The two laws, the depths they were fitted on, and the model they belong to.

    ``t_f`` gives seconds, ``k`` 1/s, both from the start depth in metres.
    """

    t_f: PowerLaw
    k: PowerLaw
    fit_depths_m: tuple
    model: DepthModel

    @property
    def depth_range_m(self):
        """Return the ``(shallowest, deepest)`` depth the laws were fitted on [m]."""
        return min(self.fit_depths_m), max(self.fit_depths_m)

    def covers(self, depth_m):
        """Tell whether ``depth_m`` lies inside the fitted range."""
        lo, hi = self.depth_range_m
        return lo <= depth_m <= hi

    def to_dict(self):
        """Return the YAML-ready form of the laws."""
        return {'t_f': {'coefficient': self.t_f.coefficient, 'exponent': self.t_f.exponent},
                'k': {'coefficient': self.k.coefficient, 'exponent': self.k.exponent},
                'fit_depths_m': list(self.fit_depths_m),
                'model': {'damping_per_s': self.model.damping_per_s,
                          'u_max': self.model.u_max}}

    @classmethod
    def from_dict(cls, data):
        """Build laws from ``to_dict`` output; raise ``ValueError`` if malformed."""
        try:
            laws = cls(PowerLaw(float(data['t_f']['coefficient']),
                                float(data['t_f']['exponent'])),
                       PowerLaw(float(data['k']['coefficient']), float(data['k']['exponent'])),
                       tuple(float(h) for h in data['fit_depths_m']),
                       DepthModel(float(data['model']['damping_per_s']),
                                  float(data['model']['u_max'])))
        except (KeyError, TypeError) as error:
            raise ValueError(f'malformed fitted-laws data: {error!r}') from None
        numbers = [laws.t_f.coefficient, laws.t_f.exponent, laws.k.coefficient,
                   laws.k.exponent, *laws.fit_depths_m]
        if not np.all(np.isfinite(numbers)) or not laws.fit_depths_m:
            raise ValueError('fitted laws must hold finite numbers and fit depths')
        return laws


@dataclass(frozen=True)
class FitResult:
    """Fitted laws and the search results they were fitted to."""

    laws: FittedLaws
    search_t_f_s: tuple
    search_k_per_s: tuple


def fit_laws(depths_m=PAPER_FIT_DEPTHS_M, model=DepthModel()):
    """Search each depth (start at rest, surface target) and fit both power laws."""
    results = [search_exponential(ManeuverRequest(float(h), model=model)) for h in depths_m]
    t_f = np.array([r.t_f_s for r in results])
    k = np.array([r.k_per_s for r in results])
    laws = FittedLaws(PowerLaw.fit(depths_m, t_f), PowerLaw.fit(depths_m, k),
                      tuple(float(h) for h in depths_m), model)
    return FitResult(laws, tuple(t_f), tuple(k))


def default_laws_path():
    """
    Locate ``config/fitted_laws.yaml``: a ROS install's share, the source tree, or pip's.

    ``ament_index_python`` finds the share directory of a colcon install (what
    ``ros2 run`` uses); in a checkout the file sits beside the package; a plain pip
    install puts the package's data files under ``sys.prefix/share``.
    """
    candidates = []
    try:
        from ament_index_python.packages import get_package_share_directory
        candidates.append(Path(get_package_share_directory('subdive_ros')) / 'config')
    except (ImportError, LookupError, OSError, ValueError):
        pass
    candidates.append(Path(__file__).resolve().parents[2] / 'config')
    candidates.append(Path(sys.prefix) / 'share' / 'subdive_ros' / 'config')
    for directory in candidates:
        if (directory / LAWS_FILE_NAME).is_file():
            return directory / LAWS_FILE_NAME
    raise FileNotFoundError(f'{LAWS_FILE_NAME} not found in any of '
                            f'{", ".join(str(c) for c in candidates)}')


def load_laws(path=None):
    """Read fitted laws from ``path`` (default: ``default_laws_path()``)."""
    path = Path(path) if path is not None else default_laws_path()
    with open(path, encoding='utf-8') as stream:
        return FittedLaws.from_dict(yaml.safe_load(stream))


def save_laws(laws, path, fit_result=None):
    """Write laws (and, for people reading the file, the search data behind them)."""
    data = laws.to_dict()
    if fit_result is not None:
        data['search_t_f_s'] = [float(t) for t in fit_result.search_t_f_s]
        data['search_k_per_s'] = [float(k) for k in fit_result.search_k_per_s]
    header = ('# Power laws t_f = c * h0**e [s] and k = c * h0**e [1/s], h0 in metres,\n'
              '# fitted to direct-search results; regenerate with `subdive fit --write`.\n')
    with open(path, 'w', encoding='utf-8') as stream:
        stream.write(header)
        yaml.safe_dump(data, stream, sort_keys=False)


def plan_with_laws(request, laws):
    """
    Return the profile the laws give for ``request``, lengthened if needed to be admissible.

    ``request`` must start at rest and target the surface, at a depth the laws cover;
    the shape ``k t_f`` of the law is kept and ``t_f`` stretched
    (``search.stretch_until_admissible``). Raises ``NoAdmissibleProfile`` if the law's
    shape fails for another reason (the depth floor): the caller then searches.
    """
    t_f = float(laws.t_f(request.start_depth_m))
    return stretch_until_admissible(request, float(laws.k(request.start_depth_m)) * t_f, t_f)

"""
Figures in the layout of the paper: Fig. 3/4 (one maneuver) and Fig. 6 (Monte Carlo).

Four panels: (a) depth [m, axis inverted: down is deeper], (b) velocity [m/s],
(c) acceleration [m/s^2], (d) command ``u`` [m/s^3] with the ``+-u_max`` lines.
matplotlib is imported inside the functions (Agg backend), so the rest of the package
imports without it.
"""

PANELS = (('(a) depth [m]', 0), ('(b) velocity [m/s]', 1), ('(c) acceleration [m/s$^2$]', 2))


def _figure(title):
    """Return a new 2 x 2 figure and its four axes (a)-(d), with labels."""
    import matplotlib
    matplotlib.use('Agg')
    from matplotlib import pyplot

    figure, axes = pyplot.subplots(2, 2, figsize=(11, 7.5), sharex=True)
    axes = axes.ravel()
    for axis, label in zip(axes, [p[0] for p in PANELS] + ['(d) command u [m/s$^3$]']):
        axis.set_ylabel(label)
        axis.grid(True, alpha=0.3)
    for axis in axes[2:]:
        axis.set_xlabel('time [s]')
    axes[0].invert_yaxis()
    figure.suptitle(title)
    return figure, axes


def _draw(axes, result, style, label):
    """Draw the states and command of one ``SimulationResult`` on the four axes."""
    for _, row in PANELS:
        axes[row].plot(result.times_s, result.states[row], label=label, **style)
    axes[3].step(result.times_s, result.u, where='post', label=label, **style)


def _u_max_lines(axis, u_max):
    """Mark ``+-u_max`` on the command axis."""
    for sign in (1.0, -1.0):
        axis.axhline(sign * u_max, color='k', linestyle=':', linewidth=1.0,
                     label='$\\pm u_{max}$' if sign > 0 else None)


def _save(figure, axes, path):
    """Add legends, write ``path`` (PNG) and close the figure; return ``path``."""
    from matplotlib import pyplot

    for axis in axes:
        if axis.get_legend_handles_labels()[0]:
            axis.legend(fontsize='small')
    figure.tight_layout()
    figure.savefig(path, dpi=100)
    pyplot.close(figure)
    return path


def plot_maneuver(result, path, title='Maneuver', comparison=None):
    """
    Plot one ``SimulationResult`` as the paper's Fig. 3 (Fig. 4 with ``comparison``).

    The reference (dashed) and the simulation (red) of ``result``; ``comparison``, e.g. the
    linear baseline, is overlaid in blue. Returns ``path``.
    """
    figure, axes = _figure(title)
    if result.reference_states is not None:
        for _, row in PANELS:
            axes[row].plot(result.times_s, result.reference_states[row], color='k',
                           linestyle='--', linewidth=1.0, label='reference')
        axes[3].plot(result.times_s, result.reference_u, color='k', linestyle='--',
                     linewidth=1.0, label='reference')
    _draw(axes, result, {'color': 'tab:red', 'linewidth': 1.5}, result.label or 'simulated')
    if comparison is not None:
        _draw(axes, comparison, {'color': 'tab:blue', 'linewidth': 1.5},
              comparison.label or 'comparison')
    _u_max_lines(axes[3], result.u_max)
    return _save(figure, axes, path)


def plot_plan(trajectory, path, title='Plan', samples=2001):
    """
    Plot a planned reference (an ``ExponentialProfile`` or ``RateLimitedProfile``).

    Its depth, velocity, acceleration and command from 0 to ``t_f``, with ``+-u_max``.
    Returns ``path``.
    """
    import numpy as np

    times = np.linspace(0.0, trajectory.duration_s, samples)
    states = trajectory.states(times)
    figure, axes = _figure(title)
    for _, row in PANELS:
        axes[row].plot(times, states[row], color='k', linewidth=1.5, label='reference')
    axes[3].plot(times, trajectory.u(times), color='k', linewidth=1.5, label='reference')
    _u_max_lines(axes[3], trajectory.model.u_max)
    return _save(figure, axes, path)


def plot_monte_carlo(result, path, title=None):
    """
    Plot every run of a ``MonteCarloResult`` kept with histories, overlaid (Fig. 6).

    Raises ``ValueError`` when the runs were made without ``keep_histories``.
    """
    if result.histories is None:
        raise ValueError('the Monte Carlo result has no histories: run it with '
                         'keep_histories=True')
    if title is None:
        title = f'Monte Carlo: {result.n_runs} runs, h0 uniform'
    figure, axes = _figure(title)
    style = {'linewidth': 0.6, 'alpha': 0.5}
    for history in result.histories:
        _draw(axes, history, style, None)
    _u_max_lines(axes[3], result.u_max)
    return _save(figure, axes, path)

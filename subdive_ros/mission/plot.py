"""The mission plot: depth, velocity, acceleration and u against time, from the bag."""

from .summary import read_bag, state_series


def plot_mission(bag_path, plot_path, summary):
    """Plot depth, velocity, acceleration and u against time since the plan start."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    import numpy as np
    bag = read_bag(bag_path)
    times, states = state_series(bag)
    t0 = summary.plan_start_s
    keep = (times >= t0 - 5.0) & (times <= t0 + summary.t_f_s + 5.0)
    u_times = np.array([ts * 1e-9 for ts, _, _ in bag.get('/u_ref', [])])
    u_values = np.array([m.data for _, _, m in bag.get('/u_ref', [])])
    u_keep = (u_times >= t0 - 5.0) & (u_times <= t0 + summary.t_f_s + 5.0)
    figure, axes = plt.subplots(4, 1, sharex=True, figsize=(8, 9))
    labels = ('depth [m]', 'velocity [m/s]', 'acceleration [m/s$^2$]')
    for axis, signal_values, label in zip(axes, states, labels):
        axis.plot(times[keep] - t0, signal_values[keep])
        axis.set_ylabel(label)
        axis.grid(True)
    axes[3].step(u_times[u_keep] - t0, u_values[u_keep], where='post', label='u_ref (bag)')
    axes[3].step(times[keep] - t0, states[3, keep], where='pre', label='u applied (state)',
                 alpha=0.6)
    axes[3].axhline(summary.u_max, color='k', linestyle=':', linewidth=0.8)
    axes[3].axhline(-summary.u_max, color='k', linestyle=':', linewidth=0.8)
    axes[3].set_ylabel('u [m/s$^3$]')
    axes[3].set_xlabel('time since plan start [s, simulated]')
    axes[3].legend(loc='best')
    axes[3].grid(True)
    axes[0].set_title(f'{summary.depth_m:g} m mission: t_f = {summary.t_f_s:.1f} s, '
                      f'{summary.method}')
    figure.tight_layout()
    figure.savefig(plot_path, dpi=100)
    plt.close(figure)


def plot_fleet(bag_path, plot_path, namespaces, summaries):
    """Plot every vehicle's depth, velocity, acceleration and u against its own plan start."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    figure, axes = plt.subplots(4, 1, sharex=True, figsize=(8, 9))
    labels = ('depth [m]', 'velocity [m/s]', 'acceleration [m/s$^2$]', 'u applied [m/s$^3$]')
    for name, summary in zip(namespaces, summaries):
        times, states = state_series(read_bag(bag_path, decode=('/state',),
                                              namespace=f'/{name}'))
        t0 = summary.plan_start_s
        keep = (times >= t0 - 5.0) & (times <= t0 + summary.t_f_s + 5.0)
        for axis, values in zip(axes, states):
            axis.plot(times[keep] - t0, values[keep],
                      label=f'/{name} ({summary.depth_m:g} m)')
    for axis, label in zip(axes, labels):
        axis.set_ylabel(label)
        axis.grid(True)
    axes[0].legend(loc='best')
    axes[3].set_xlabel('time since the plan start of each vehicle [s, simulated]')
    axes[0].set_title(f'fleet of {len(namespaces)}: one world, one clock')
    figure.tight_layout()
    figure.savefig(plot_path, dpi=100)
    plt.close(figure)

"""Benchmark the robustness Monte Carlo: open vs closed loop, the issue's targets, wall time."""

from dataclasses import replace
import os
import sys

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'

from subdive_ros.studies.campaign import run_robustness  # noqa: E402
from subdive_ros.studies.robustness import (format_robustness_table,  # noqa: E402
                                            RobustnessConfig, targets_met)


def bench(config, label):
    """Run ``config``, print its table, targets and wall time; return whether targets hold."""
    result = run_robustness(config)
    print(f'== {label}')
    print(format_robustness_table(result))
    print(f'wall time {result.wall_time_s:.1f} s for {config.n_runs} runs\n')
    return all(targets_met(result).values())


def main(n_runs=200):
    """Run the target scenario, then a harsher slow disturbance for information."""
    config = RobustnessConfig(n_runs=n_runs)
    held = bench(config, 'target scenario: a +-20 %, gauge 0.05 m, disturbance 10 % u_max '
                 '+ slow 1 % (600 s)')
    harsh = replace(config, dispersions=replace(config.dispersions,
                                                slow_disturbance_fraction=0.025,
                                                slow_disturbance_time_constant_s=300.0))
    bench(harsh, 'harsher, for information: slow part 2.5 % u_max, 300 s')
    print(f'targets {"HOLD" if held else "DO NOT HOLD"} in the target scenario')
    return 0 if held else 1


if __name__ == '__main__':
    sys.exit(main(int(sys.argv[1]) if len(sys.argv) > 1 else 200))

# Source this file (bash): the venv's rclpy then loads the DDS-Security middleware that
# `make sros2` built (scripts/sros2_build.sh) instead of the wheels' Fast DDS.
#
# The wheels' librcl links librmw_fastrtps_cpp.so and libfastrtps.so.2.14 by name, and
# their RPATHs point outside the venv, so the loader takes them from LD_LIBRARY_PATH:
# the built prefix first, then the venv's libraries. The venv's ros_wheels_bootstrapper
# (a .pth file) would otherwise re-execute Python with an LD_LIBRARY_PATH of its own in
# no fixed order; _ROS_WHEELS_BOOTSTRAP_COMPLETE tells it this one is complete.
# SUBDIVE_VENV names another venv (default: .venv beside this directory). Security itself
# is then switched on with ROS_SECURITY_KEYSTORE, ROS_SECURITY_ENABLE=true and
# ROS_SECURITY_STRATEGY=Enforce (README, "Security").

subdive_sros2_here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
subdive_sros2_venv=${SUBDIVE_VENV:-$subdive_sros2_here/../.venv}
if subdive_sros2_prefix=$("$subdive_sros2_here/sros2_build.sh" --prefix "$subdive_sros2_venv")
then
    subdive_sros2_venv=$(cd "$subdive_sros2_venv" && pwd)
    subdive_sros2_path=$subdive_sros2_prefix/lib:$subdive_sros2_venv/lib
    for subdive_sros2_libs in "$subdive_sros2_venv"/lib/python3*/site-packages/ros_*.libs; do
        subdive_sros2_path=$subdive_sros2_path:$subdive_sros2_libs
    done
    export LD_LIBRARY_PATH=$subdive_sros2_path${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}
    export _ROS_WHEELS_BOOTSTRAP_COMPLETE=1
    export RMW_IMPLEMENTATION=rmw_fastrtps_cpp
    export SUBDIVE_SROS2_PREFIX=$subdive_sros2_prefix
    unset subdive_sros2_path subdive_sros2_libs
    unset subdive_sros2_here subdive_sros2_venv subdive_sros2_prefix
else
    unset subdive_sros2_here subdive_sros2_venv subdive_sros2_prefix
    false
fi

#!/usr/bin/env bash
# Build a DDS-Security middleware for the venv: Fast-CDR, Fast DDS with -DSECURITY=ON and
# rmw_fastrtps (shared_cpp, cpp) against it, with colcon, from ../shared/third_party.
#
# Usage: scripts/sros2_build.sh [--prefix] VENV
# Prints the install prefix on its last line (with --prefix: only that, or fails if it is
# not built yet). The prefix is a cache outside the repository,
# ${SUBDIVE_CACHE:-${XDG_CACHE_HOME:-~/.cache}/subdive_ros}/sros2-<key>, keyed by the hash
# of the tarballs, the build requirements and the CMake options: once complete (its stamp
# .complete is written last) the script does nothing; an interrupted or failed build
# resumes from its build trees (<prefix>.work) where it stopped.
# The build runs under `nice -n 19` with at most 2 jobs; sources and build trees are
# deleted after.
#
# The wheels' Fast DDS has HAVE_SECURITY 0; the same tag built with SECURITY=ON has the
# builtin PKI-DH, Permissions-Access-Control and AES-GCM plugins. rmw_fastrtps is rebuilt
# because Fast DDS's listener classes change their layout with HAVE_SECURITY. Fast-CDR is
# built too, so that no include path of the build points at the venv's Fast DDS headers.
set -euo pipefail

only_prefix=false
if [ "${1:-}" = --prefix ]; then
    only_prefix=true
    shift
fi
venv=$(cd "${1:?usage: $0 [--prefix] VENV}" && pwd)
here=$(cd "$(dirname "$0")" && pwd)
third_party=${SUBDIVE_THIRD_PARTY:-$(cd "$here/../.." && pwd)/shared/third_party}
tarballs=(Fast-CDR-2.2.5.tar.gz Fast-DDS-2.14.5.tar.gz rmw_fastrtps-jazzy-8.4.1.tar.gz)
apt_packages=(libssl-dev libasio-dev libtinyxml2-dev)
jobs=2

for tarball in "${tarballs[@]}"; do
    if [ ! -f "$third_party/$tarball" ]; then
        echo "sros2_build: $third_party/$tarball not found (set SUBDIVE_THIRD_PARTY)" >&2
        exit 1
    fi
done
# -O1 rather than Release's -O3: the build takes less time; the test nodes are Python.
cmake_args=(-DCMAKE_BUILD_TYPE=Release '-DCMAKE_CXX_FLAGS_RELEASE=-O1 -DNDEBUG' -DBUILD_TESTING=OFF
            -DSECURITY=ON -DSQLITE3_SUPPORT=OFF -DCOMPILE_TOOLS=OFF -DCOMPILE_EXAMPLES=OFF
            -DTHIRDPARTY_Asio=OFF -DTHIRDPARTY_TinyXML2=OFF -DTHIRDPARTY_fastcdr=OFF)
key=$( (cd "$third_party" && sha256sum "${tarballs[@]}"
        sha256sum "$here/sros2_build_requirements.txt" | cut -d' ' -f1
        echo "${cmake_args[*]}") | sha256sum | cut -c1-16)
cache=${SUBDIVE_CACHE:-${XDG_CACHE_HOME:-$HOME/.cache}/subdive_ros}
prefix=$cache/sros2-$key
if [ -f "$prefix/.complete" ]; then
    echo "$prefix"
    exit 0
fi
if $only_prefix; then
    echo "sros2_build: the DDS-Security middleware is not built ($prefix): run make sros2" >&2
    exit 1
fi

missing=()
for package in "${apt_packages[@]}"; do
    dpkg-query -W -f='${Status}' "$package" 2>/dev/null | grep -q 'install ok installed' \
        || missing+=("$package")
done
if [ ${#missing[@]} -gt 0 ]; then
    echo "sros2_build: installing ${missing[*]}" >&2
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq
    apt-get install -y -qq --no-install-recommends "${missing[@]}" >&2
fi
"$venv/bin/pip" install --quiet -r "$here/sros2_build_requirements.txt" >&2

work=$prefix.work
if [ ! -f "$work/.extracted" ]; then
    rm -rf "$work" "$prefix"
    mkdir -p "$work/src"
    for tarball in "${tarballs[@]}"; do
        tar -xzf "$third_party/$tarball" -C "$work/src"
    done
    rm -rf "$work/src/rmw_fastrtps-8.4.1/rmw_fastrtps_dynamic_cpp"
    touch "$work/.extracted"
fi
# The venv's tracetools exports -llttng-ust; the wheels bundle lttng-ust under a hashed
# name, which the loader then finds beside the wheels' own libraries (sros2_env.sh).
lttng=$(ls "$venv"/lib/python3*/site-packages/ros_tracetools.libs/liblttng-ust-[0-9a-f]*.so.*)
mkdir -p "$work/link"
ln -sf "$lttng" "$work/link/liblttng-ust.so"

echo "sros2_build: building into $prefix (log: $work/build.log)" >&2
(
    cd "$work"
    export PATH=$venv/bin:$PATH
    export CMAKE_PREFIX_PATH=$venv AMENT_PREFIX_PATH=$venv
    export CMAKE_BUILD_PARALLEL_LEVEL=$jobs MAKEFLAGS=-j$jobs LIBRARY_PATH=$work/link
    nice -n 19 "$venv/bin/colcon" --log-base "$work/log" build \
        --base-paths src --build-base "$work/build" --install-base "$prefix" \
        --merge-install --executor sequential --event-handlers console_direct+ \
        --cmake-args "${cmake_args[@]}" -DPython3_EXECUTABLE="$venv/bin/python"
) >"$work/build.log" 2>&1 || {
    tail -40 "$work/build.log" >&2
    echo "sros2_build: the build failed; its log is $work/build.log" >&2
    exit 1
}
grep -q builtin.PKI-DH "$prefix/lib/libfastrtps.so" \
    || { echo "sros2_build: $prefix/lib/libfastrtps.so has no PKI-DH plugin" >&2; exit 1; }
mv "$work/build.log" "$prefix/build.log"
rm -rf "$work"
touch "$prefix/.complete"
echo "$prefix"

#!/usr/bin/env bash
# Builds ORB-SLAM2 with Desc++ from the source snapshots in ../shared/third_party:
#
#   bash integrations/orbslam/orbslam2/build.sh [BUILD_DIR]      # prints BUILD_DIR/bin/stereo_kitti
#
# Unpacks Pangolin v0.6 and ORB-SLAM2 (f2e6f51) into BUILD_DIR (default: $DESCPP_ORBSLAM2_BUILD, else
# ~/.cache/descpp/orbslam2), applies this folder's patches in order (01: OpenCV 4.6 / GCC 12 fixes;
# 02: Desc++ in Frame::ExtractORB through the kit in integrations/orbslam; 03: a headless mode and a
# per-frame log in the stereo example) and builds Pangolin, DBoW2, g2o, ORB-SLAM2 and the kit against
# the LibTorch inside the active Python's torch wheel. A second call reuses every stage whose inputs
# (sources, patches, kit files, this script) are unchanged. Needs cmake, g++, libopencv-dev,
# libeigen3-dev, libglew-dev and libgl1-mesa-dev (Pangolin's viewer library links OpenGL even when
# no window is opened). ORB-SLAM2 is GPLv3: its build stays out of descpp's tree and wheel.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
kit="$(cd "$here/.." && pwd)"
repo="$(cd "$kit/../.." && pwd)"
third="${DESCPP_THIRD_PARTY:-$repo/../shared/third_party}"
out="${1:-${DESCPP_ORBSLAM2_BUILD:-$HOME/.cache/descpp/orbslam2}}"
jobs="${JOBS:-$(nproc)}"
python="${PYTHON:-python3}"

orb_tar="$third/ORB_SLAM2-f2e6f51.tar.gz"
pangolin_tar="$third/Pangolin-v0.6.tar.gz"
for f in "$orb_tar" "$pangolin_tar"; do
  [ -f "$f" ] || { echo "build.sh: $f not found (set DESCPP_THIRD_PARTY to the folder holding it)" >&2; exit 2; }
done
for tool in cmake g++ make patch; do
  command -v "$tool" >/dev/null || { echo "build.sh: $tool not found (apt-get install cmake g++ make patch)" >&2; exit 2; }
done
torch_prefix="$("$python" -c 'import torch; print(torch.utils.cmake_prefix_path)')" ||
  { echo "build.sh: $python cannot import torch (activate descpp's environment or set PYTHON)" >&2; exit 2; }
mkdir -p "$out"
out="$(cd "$out" && pwd)"
log="$out/build.log"

digest() { cat "$@" | sha256sum | cut -c1-16; }
fresh_log=1
run() {  # a build step, its output appended to this call's log; on failure the log's end is shown
  if [ "$fresh_log" = 1 ]; then : >"$log"; fresh_log=0; fi
  "$@" >>"$log" 2>&1 || { echo "build.sh: failed: $*" >&2; tail -n 40 "$log" >&2; exit 1; }
}
# A stage runs again only when its stamp (a digest of everything it reads) changes.
stage_done() { [ -f "$out/$1.stamp" ] && [ "$(cat "$out/$1.stamp")" = "$2" ]; }

pangolin_key="$(digest "$pangolin_tar" "$0")"
if ! stage_done pangolin "$pangolin_key"; then
  echo "building Pangolin v0.6 (log: $log)" >&2
  rm -rf "$out/src/Pangolin" "$out/pangolin-build" "$out/pangolin"
  mkdir -p "$out/src"
  tar xzf "$pangolin_tar" -C "$out/src"
  off=""
  for o in TESTS TOOLS EXAMPLES PANGOLIN_PYTHON PYPANGOLIN_MODULE PANGOLIN_VIDEO PANGOLIN_FFMPEG \
           PANGOLIN_LIBREALSENSE PANGOLIN_LIBREALSENSE2 PANGOLIN_OPENNI PANGOLIN_OPENNI2 PANGOLIN_LIBUVC \
           PANGOLIN_DEPTHSENSE PANGOLIN_TELICAM PANGOLIN_PLEORA PANGOLIN_LIBDC1394 PANGOLIN_V4L \
           PANGOLIN_TOON PANGOLIN_LIBOPENEXR PANGOLIN_ZSTD PANGOLIN_LZ4; do
    off="$off -DBUILD_$o=OFF"
  done
  # shellcheck disable=SC2086  # $off is a list of flags
  run cmake -S "$out/src/Pangolin" -B "$out/pangolin-build" -DCMAKE_BUILD_TYPE=Release \
      -DCMAKE_INSTALL_PREFIX="$out/pangolin" $off
  run cmake --build "$out/pangolin-build" -j "$jobs"
  run cmake --install "$out/pangolin-build"
  echo "$pangolin_key" >"$out/pangolin.stamp"
fi

orb_key="$(digest "$orb_tar" "$here"/*.patch "$kit"/CMakeLists.txt "$kit"/*.cc "$kit"/*.h "$0" "$out/pangolin.stamp")"
if ! stage_done orbslam2 "$orb_key"; then
  echo "building DBoW2, g2o, ORB-SLAM2 and the Desc++ kit (log: $log)" >&2
  rm -rf "$out/src/ORB_SLAM2" "$out/bin"
  tar xzf "$orb_tar" -C "$out/src"
  src="$out/src/ORB_SLAM2"
  for p in "$here"/[0-9][0-9]-*.patch; do
    run patch -d "$src" -p1 --forward -i "$p"
  done
  # DBoW2 and g2o depend on the sources and patch 01 only: their libraries (and g2o's generated
  # config.h) are kept aside and restored while those are unchanged.
  thirdparty_key="$(digest "$orb_tar" "$here"/01-*.patch "$0")"
  if stage_done thirdparty "$thirdparty_key"; then
    cp -a "$out/thirdparty/DBoW2/lib" "$src/Thirdparty/DBoW2/"
    cp -a "$out/thirdparty/g2o/lib" "$out/thirdparty/g2o/config.h" "$src/Thirdparty/g2o/"
  else
    rm -rf "$out/thirdparty"
    for lib in DBoW2 g2o; do
      run cmake -S "$src/Thirdparty/$lib" -B "$src/Thirdparty/$lib/build" -DCMAKE_BUILD_TYPE=Release
      run cmake --build "$src/Thirdparty/$lib/build" -j "$jobs"
      mkdir -p "$out/thirdparty/$lib"
      cp -a "$src/Thirdparty/$lib/lib" "$out/thirdparty/$lib/"
    done
    cp -a "$src/Thirdparty/g2o/config.h" "$out/thirdparty/g2o/"
    echo "$thirdparty_key" >"$out/thirdparty.stamp"
  fi
  run cmake -S "$src" -B "$src/build" -DCMAKE_BUILD_TYPE=Release -DDESCPP_KIT="$kit" \
      -DCMAKE_PREFIX_PATH="$torch_prefix;$out/pangolin"
  run cmake --build "$src/build" -j "$jobs" --target stereo_kitti
  mkdir -p "$out/bin"
  ln -sf "$src/Examples/Stereo/stereo_kitti" "$out/bin/stereo_kitti"
  echo "$orb_key" >"$out/orbslam2.stamp"
fi
echo "$out/bin/stereo_kitti"

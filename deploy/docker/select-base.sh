#!/usr/bin/env bash
# Print the L4T JetPack base image (nvcr.io/nvidia/l4t-jetpack:r36.x.y) for this Jetson's L4T release,
# read from /etc/nv_tegra_release, for deploy/docker/Dockerfile's BASE_IMAGE:
#
#   docker build --build-arg BASE_IMAGE="$(deploy/docker/select-base.sh)" ...
#
# Usage: select-base.sh [--ort-index | --build-args] [NV_TEGRA_RELEASE]
#   NV_TEGRA_RELEASE  the release file to read (default /etc/nv_tegra_release; any path, for tests)
#   --ort-index       print the Jetson AI Lab pip index for onnxruntime-gpu (ORT_INDEX_URL) instead
#   --build-args      print BASE_IMAGE, ORT_INDEX_URL and ORT_VERSION as docker build arguments
#                     (docker build $(select-base.sh --build-args) -f deploy/docker/Dockerfile .)
#
# Supported: JetPack 6 (L4T R36): 36.2.x, 36.3.x and 36.4.x. A container's CUDA and TensorRT must match
# the board's driver, so the image follows the release: r36.2.0, r36.3.0, and r36.4.0 for every 36.4.x
# (JetPack 6.1, 6.2 and 6.2.1 share CUDA 12.6 and TensorRT 10.3; NVIDIA published no later
# l4t-jetpack tag for them).
#
# Exit codes: 0 printed; 2 usage error; 3 not a Jetson (no or unreadable release file);
#             4 a Jetson with an L4T release this deployment does not support (e.g. JetPack 5, R35).
set -euo pipefail

usage() {
    sed -n '2,/^set -euo/p' "$0" | sed -e '$d' -e 's/^# \{0,1\}//'
}

what=image
release_file=/etc/nv_tegra_release
file_given=0
while [ $# -gt 0 ]; do
    case "$1" in
        -h|--help) usage; exit 0 ;;
        --ort-index) what=index; shift ;;
        --build-args) what=args; shift ;;
        -*) echo "select-base.sh: unknown option $1 (see --help)" >&2; exit 2 ;;
        *) [ "$file_given" -eq 0 ] || { echo "select-base.sh: one release file only" >&2; exit 2; }
           release_file="$1"; file_given=1; shift ;;
    esac
done

if [ ! -r "$release_file" ]; then
    echo "select-base.sh: $release_file not found: this is not an NVIDIA Jetson (L4T), or give the path of" \
         "its nv_tegra_release file. Elsewhere, pass --build-arg BASE_IMAGE=nvcr.io/nvidia/l4t-jetpack:r36.4.0" \
         "yourself when building for a Jetson." >&2
    exit 3
fi

# The first line reads e.g. "# R36 (release), REVISION: 3.0, GCID: 36191598, BOARD: generic, EABI: aarch64, ..."
line="$(head -n 1 "$release_file")"
if [[ ! "$line" =~ R([0-9]+)[[:space:]]*\(release\),[[:space:]]*REVISION:[[:space:]]*([0-9]+)\.([0-9]+) ]]; then
    echo "select-base.sh: $release_file does not look like an L4T release file (first line: '$line')" >&2
    exit 3
fi
major="${BASH_REMATCH[1]}"
minor="${BASH_REMATCH[2]}"
patch="${BASH_REMATCH[3]}"
release="$major.$minor.$patch"

case "$major.$minor" in
    # ort: the onnxruntime-gpu version to pin (the Dockerfile's default); empty: the newest on the index.
    36.2) tag=r36.2.0; index=https://pypi.jetson-ai-lab.io/jp6/cu122; ort="" ;;
    36.3) tag=r36.3.0; index=https://pypi.jetson-ai-lab.io/jp6/cu122; ort="" ;;
    36.4) tag=r36.4.0; index=https://pypi.jetson-ai-lab.io/jp6/cu126; ort=1.23.0 ;;
    35.*|34.*|32.*)
        echo "select-base.sh: L4T R$release is JetPack 5 or older; s2p2-edge's deployment needs JetPack 6" \
             "(L4T R36.2 or newer: Python 3.10, CUDA 12). Flash the board with JetPack 6." >&2
        exit 4 ;;
    *)
        echo "select-base.sh: L4T R$release is not a release this script knows (supported: R36.2, R36.3," \
             "R36.4). If NVIDIA publishes nvcr.io/nvidia/l4t-jetpack:r$release, pass it as" \
             "--build-arg BASE_IMAGE yourself." >&2
        exit 4 ;;
esac

image="nvcr.io/nvidia/l4t-jetpack:$tag"
case "$what" in
    image) echo "$image" ;;
    index) echo "$index" ;;
    args) echo "--build-arg BASE_IMAGE=$image --build-arg ORT_INDEX_URL=$index --build-arg ORT_VERSION=$ort" ;;
esac

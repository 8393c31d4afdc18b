#!/usr/bin/env bash
# Run the s2p2-edge container (deploy/docker/Dockerfile) on the Jetson: GPU, camera, network, volumes.
#
# Usage: run.sh [--dry-run] [--hotplug] [--image IMAGE] [--name NAME] [--config-dir DIR]
#               [--cache-dir DIR|VOLUME] [--models DIR] [-- SERVE-ARGS...]
#   --dry-run     print the docker command instead of running it
#   --hotplug     give the container every video4linux and USB device node, present and future, through
#                 device cgroup rules (see below) instead of the RealSense's current nodes
#   --image       the image (default s2p2-edge:jetson)
#   --name        the container's name (default s2p2-edge)
#   --config-dir  the host folder mounted read-only as /etc/s2p2-edge: serve.toml, zenoh/*.json5 and
#                 zenoh/certs/ (default /etc/s2p2-edge; the image's own copy is used when it is absent)
#   --cache-dir   the TensorRT engine cache: a docker volume name (default s2p2-edge-trt, which docker
#                 fills from the image with the right owner) or an absolute host folder, which must be
#                 writable by the container's user, uid 10001
#   --models DIR  a host folder with your exported i3rs.onnx, mounted read-only as /opt/s2p2-edge/models
#   SERVE-ARGS    appended to `s2p2-edge serve --config /etc/s2p2-edge/serve.toml`; they override the file
#
# What the options do and why:
#   --runtime nvidia   the NVIDIA container runtime maps the Jetson's GPU (/dev/nvhost-*, /dev/nvmap) and
#                      the driver libraries into the container; TensorRT and CUDA need it.
#   --network host     zenoh listens and connects on the wheelchair's own interfaces: no port mapping, no
#                      NAT between the planner and a router or controller on this computer, and the
#                      endpoints in serve.toml mean the same inside and outside the container.
#   the camera         librealsense opens the camera's /dev/video* nodes (UVC, character major 81) and its
#                      USB device node /dev/bus/usb/BBB/DDD (major 189). By default this script passes
#                      exactly the nodes of the RealSense cameras plugged in now (--device, found through
#                      sysfs by Intel's USB vendor id 8086): least privilege, but a camera unplugged and
#                      plugged in again gets new nodes the container cannot see, so the container must be
#                      restarted (--restart does that when serve gives up). --hotplug instead allows the
#                      two device majors by cgroup rule (--device-cgroup-rule 'c 81:* rmw' and
#                      'c 189:* rmw') and bind-mounts the host's /dev, so replugged cameras appear; that
#                      also opens every other camera and USB device to the container. Never --privileged.
#   --group-add        the host's video and plugdev group ids, which own those nodes on the host (the
#                      udev rule 99-s2p2-realsense.rules gives plugdev the RealSense's USB node), so the
#                      container's non-root user may open them.
#   volumes            /etc/s2p2-edge read-only (configuration and certificates), the TensorRT engine
#                      cache at /var/cache/s2p2-edge/trt (built once per model and TensorRT version).
#
# Environment, for testing: S2P2_SYSFS (default /sys) is where the cameras are looked up.
# Exit codes: 0 ran (or printed), 1 no RealSense camera found without --hotplug, 2 usage error;
# otherwise docker's own exit code.
set -euo pipefail

usage() {
    sed -n '2,/^set -euo/p' "$0" | sed -e '$d' -e 's/^# \{0,1\}//'
}

dry_run=0
hotplug=0
image=s2p2-edge:jetson
name=s2p2-edge
config_dir=/etc/s2p2-edge
cache=s2p2-edge-trt
models=""
serve_args=()
sysfs="${S2P2_SYSFS:-/sys}"

need_value() {
    [ "$2" -ge 2 ] || { echo "run.sh: $1 needs a value (see --help)" >&2; exit 2; }
}

while [ $# -gt 0 ]; do
    case "$1" in
        -h|--help) usage; exit 0 ;;
        --dry-run) dry_run=1; shift ;;
        --hotplug) hotplug=1; shift ;;
        --image) need_value "$1" $#; image="$2"; shift 2 ;;
        --name) need_value "$1" $#; name="$2"; shift 2 ;;
        --config-dir) need_value "$1" $#; config_dir="$2"; shift 2 ;;
        --cache-dir) need_value "$1" $#; cache="$2"; shift 2 ;;
        --models) need_value "$1" $#; models="$2"; shift 2 ;;
        --) shift; serve_args=("$@"); break ;;
        *) echo "run.sh: unknown argument $1 (see --help)" >&2; exit 2 ;;
    esac
done

cmd=(docker run --detach --name "$name" --restart unless-stopped --stop-timeout 10
     --runtime nvidia --network host)

# The container's user must be in the groups that own the device nodes on the host (numeric ids:
# the names inside the image may map to other numbers).
for group in video plugdev; do
    gid="$(getent group "$group" | cut -d: -f3 || true)"
    if [ -n "$gid" ]; then
        cmd+=(--group-add "$gid")
    fi
done

if [ "$hotplug" -eq 1 ]; then
    cmd+=(--device-cgroup-rule 'c 81:* rmw' --device-cgroup-rule 'c 189:* rmw' -v /dev:/dev)
else
    found=0
    for node in "$sysfs"/class/video4linux/video*; do
        [ -e "$node/device" ] || continue
        usb="$(readlink -f "$node/device")/.."   # the USB interface's parent: the USB device
        [ "$(cat "$usb/idVendor" 2>/dev/null || true)" = "8086" ] || continue
        cmd+=(--device "/dev/$(basename "$node")")
        bus="$(cat "$usb/busnum")"
        dev="$(cat "$usb/devnum")"
        usbnode="$(printf '/dev/bus/usb/%03d/%03d' "$((10#$bus))" "$((10#$dev))")"
        case " ${cmd[*]} " in
            *" $usbnode "*) ;;   # one USB node per camera, however many video nodes it has
            *) cmd+=(--device "$usbnode"); found=$((found + 1)) ;;
        esac
    done
    if [ "$found" -eq 0 ]; then
        echo "run.sh: no RealSense camera (USB vendor 8086) under $sysfs/class/video4linux; plug it in" \
             "(check with: s2p2-edge doctor), or use --hotplug to start the container without one" >&2
        exit 1
    fi
fi

if [ -d "$config_dir" ] || [ "$dry_run" -eq 1 ]; then
    cmd+=(-v "$config_dir:/etc/s2p2-edge:ro")
else
    echo "run.sh: $config_dir does not exist; the image's default configuration is used" >&2
fi
cmd+=(-v "$cache:/var/cache/s2p2-edge/trt")
if [ -n "$models" ]; then
    cmd+=(-v "$models:/opt/s2p2-edge/models:ro")
fi
cmd+=("$image" "${serve_args[@]}")

if [ "$dry_run" -eq 1 ]; then
    printf '%q ' "${cmd[@]}"
    echo
else
    exec "${cmd[@]}"
fi

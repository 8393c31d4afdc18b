#!/usr/bin/env bash
# Install s2p2-edge on an NVIDIA Jetson with JetPack 6 (L4T R36) as a systemd service.
#
# Usage: sudo deploy/install-jetson.sh [options]
#   --dry-run               print every action instead of doing it (needs no root; works on any machine)
#   --start                 (re)start the service at the end (default: enable it only)
#   --build-librealsense    build librealsense and its Python bindings from source (RSUSB backend, no
#                           kernel patches) when the pyrealsense2 wheel from PyPI does not fit the board
#   --librealsense-version TAG  the librealsense tag to build (default v2.57.2)
#   --ort-index URL         the pip index with onnxruntime-gpu for this JetPack (default: from the L4T
#                           release, as deploy/docker/select-base.sh --ort-index prints it)
#   --ort-version VERSION   the onnxruntime-gpu version (default 1.23.0 on jp6/cu126; empty: newest)
#   --release-file PATH     the L4T release file (default /etc/nv_tegra_release)
#   -h, --help              this text
#
# What it does, each step skipped when already done (it is safe to run again, e.g. after git pull):
#   1. apt packages: python3.10, python3.10-venv, libusb-1.0-0 (build tools with --build-librealsense)
#   2. the system user s2p2 (home /var/lib/s2p2-edge), in the groups plugdev and video
#   3. a Python 3.10 virtual environment in /opt/s2p2-edge/venv
#   4. the runtime dependencies (deploy/requirements-jetson.txt); pyrealsense2 from PyPI, or built
#      from source with --build-librealsense (if the wheel does not import, the script stops and says so)
#   5. onnxruntime-gpu from the Jetson AI Lab index (TensorRT and CUDA providers); a CPU-only
#      onnxruntime is removed first, since both install the same module
#   6. the s2p2-edge package from this checkout (pip --no-deps), the embedded model in
#      /opt/s2p2-edge/models (i3rs.onnx links to it until you put your own model there)
#   7. /etc/s2p2-edge/serve.toml and /etc/s2p2-edge/zenoh/*.json5 (a file you changed is kept and the
#      new one written beside it as FILE.dist), /etc/s2p2-edge/zenoh/certs/ for TLS certificates
#   8. the TensorRT engine cache /var/cache/s2p2-edge/trt
#   9. the udev rule /etc/udev/rules.d/99-s2p2-realsense.rules (RealSense access for plugdev)
#  10. the systemd unit /etc/systemd/system/s2p2-edge.service, enabled (started with --start)
#  11. s2p2-edge doctor --no-camera as the service user, to show what works
#
# On a machine that is not a JetPack 6 Jetson, --dry-run still prints the whole plan (for L4T R36.4)
# and exits 0; without --dry-run the script refuses before changing anything.
#
# Exit codes: 0 installed (or plan printed); 1 a step failed (the step is named); 2 usage error;
#             3 not a JetPack 6 Jetson (without --dry-run); 4 not root (without --dry-run).
set -euo pipefail

usage() {
    sed -n '2,/^set -euo/p' "$0" | sed -e '$d' -e 's/^# \{0,1\}//'
}

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
repo="$(cd "$here/.." && pwd)"
prefix=/opt/s2p2-edge
venv="$prefix/venv"
user=s2p2
confdir=/etc/s2p2-edge
cachedir=/var/cache/s2p2-edge/trt
unit=/etc/systemd/system/s2p2-edge.service
udev_rule=/etc/udev/rules.d/99-s2p2-realsense.rules

dry_run=0
start=0
build_rs=0
rs_version=v2.57.2
ort_index=""
ort_version=""
ort_version_given=0
release_file=/etc/nv_tegra_release

need_value() {
    [ "$2" -ge 2 ] || { echo "install-jetson.sh: $1 needs a value (see --help)" >&2; exit 2; }
}

while [ $# -gt 0 ]; do
    case "$1" in
        -h|--help) usage; exit 0 ;;
        --dry-run) dry_run=1; shift ;;
        --start) start=1; shift ;;
        --build-librealsense) build_rs=1; shift ;;
        --librealsense-version) need_value "$1" $#; rs_version="$2"; shift 2 ;;
        --ort-index) need_value "$1" $#; ort_index="$2"; shift 2 ;;
        --ort-version) need_value "$1" $#; ort_version="$2"; ort_version_given=1; shift 2 ;;
        --release-file) need_value "$1" $#; release_file="$2"; shift 2 ;;
        *) echo "install-jetson.sh: unknown argument $1 (see --help)" >&2; exit 2 ;;
    esac
done

say() { printf '%s\n' "$*"; }
step() { printf '\n==> %s\n' "$*"; }
skip() { printf '    skip: %s\n' "$*"; }
warn() { printf 'install-jetson.sh: warning: %s\n' "$*" >&2; }

# Every action goes through run: printed, then done unless --dry-run.
run() {
    printf '+'
    printf ' %q' "$@"
    printf '\n'
    if [ "$dry_run" -eq 0 ]; then
        "$@"
    fi
}

on_error() {
    echo "install-jetson.sh: step failed (exit $1): $2" >&2
    exit 1
}
trap 'on_error $? "$BASH_COMMAND"' ERR

# ---- where we are --------------------------------------------------------------------------------

jetson=1
if ! base_msg="$("$here/docker/select-base.sh" "$release_file" 2>&1)"; then
    jetson=0
fi
if [ "$jetson" -eq 1 ]; then
    [ -n "$ort_index" ] || ort_index="$("$here/docker/select-base.sh" --ort-index "$release_file")"
    release="$(head -n 1 "$release_file")"
else
    if [ "$dry_run" -eq 0 ]; then
        echo "install-jetson.sh: this is not a JetPack 6 Jetson: $base_msg" >&2
        exit 3
    fi
    [ -n "$ort_index" ] || ort_index=https://pypi.jetson-ai-lab.io/jp6/cu126
    release="none"
fi
if [ "$ort_version_given" -eq 0 ]; then
    case "$ort_index" in
        */jp6/cu126*) ort_version=1.23.0 ;;
        *) ort_version="" ;;
    esac
fi
if [ "$dry_run" -eq 0 ] && [ "$(id -u)" -ne 0 ]; then
    echo "install-jetson.sh: run it as root (sudo $0 ...), or with --dry-run to see the plan" >&2
    exit 4
fi

if [ "$dry_run" -eq 1 ]; then
    say "install-jetson.sh --dry-run: printing the actions, changing nothing."
    if [ "$jetson" -eq 0 ]; then
        say "Not a JetPack 6 Jetson ($base_msg); this is the plan for L4T R36.4."
    fi
fi
say "repository: $repo"
say "L4T release: $release"
say "onnxruntime-gpu: ${ort_version:-newest} from $ort_index"

installed() {  # installed PACKAGE: is the Debian package installed?
    dpkg-query -W -f='${Status}' "$1" 2>/dev/null | grep -q "install ok installed"
}

# ---- 1. apt packages -----------------------------------------------------------------------------

step "1. system packages"
packages=(python3.10 python3.10-venv libusb-1.0-0 ca-certificates)
if [ "$build_rs" -eq 1 ]; then
    packages+=(git cmake build-essential pkg-config libssl-dev libusb-1.0-0-dev libudev-dev python3.10-dev)
fi
missing=()
for p in "${packages[@]}"; do
    installed "$p" || missing+=("$p")
done
if [ "${#missing[@]}" -gt 0 ]; then
    run apt-get update
    run env DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends "${missing[@]}"
else
    skip "all of ${packages[*]} installed"
fi

# ---- 2. the service user -------------------------------------------------------------------------

step "2. user $user in plugdev and video"
for g in plugdev video; do
    if getent group "$g" >/dev/null; then
        skip "group $g exists"
    else
        run groupadd --system "$g"
    fi
done
if getent passwd "$user" >/dev/null; then
    skip "user $user exists"
else
    run useradd --system --user-group --home-dir /var/lib/s2p2-edge --create-home --shell /usr/sbin/nologin "$user"
fi
for g in plugdev video; do
    if id -nG "$user" 2>/dev/null | tr ' ' '\n' | grep -qx "$g"; then
        skip "$user is in $g"
    else
        run usermod -aG "$g" "$user"
    fi
done

# ---- 3. the virtual environment ------------------------------------------------------------------

step "3. Python 3.10 virtual environment $venv"
if [ -x "$venv/bin/python" ] && "$venv/bin/python" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 10))' 2>/dev/null; then
    skip "$venv exists (Python 3.10)"
else
    run install -d -m 0755 "$prefix"
    run python3.10 -m venv "$venv"
fi
pip=("$venv/bin/python" -m pip --disable-pip-version-check --no-cache-dir)

# ---- 4. dependencies -----------------------------------------------------------------------------

step "4. runtime dependencies (deploy/requirements-jetson.txt)"
requirements=()
while IFS= read -r line; do
    line="${line%%#*}"
    line="${line//[[:space:]]/}"
    [ -n "$line" ] || continue
    case "$line" in pyrealsense2*) rs_req="$line"; continue ;; esac
    requirements+=("$line")
done <"$here/requirements-jetson.txt"
run "${pip[@]}" install "${requirements[@]}"

if [ "$build_rs" -eq 0 ]; then
    run "${pip[@]}" install "${rs_req:-pyrealsense2}"
    if [ "$dry_run" -eq 0 ] && ! "$venv/bin/python" -c 'import pyrealsense2' 2>/dev/null; then
        echo "install-jetson.sh: the pyrealsense2 wheel from PyPI does not import on this board;" \
             "rerun with --build-librealsense to build librealsense $rs_version from source" >&2
        exit 1
    fi
else
    # librealsense with the RSUSB backend (user-space UVC over libusb: no kernel patches on L4T) and
    # the Python bindings installed straight into the virtual environment. Takes about 30 minutes.
    site="$venv/lib/python3.10/site-packages"
    src="$prefix/src/librealsense-$rs_version"
    if [ -e "$site/pyrealsense2/__init__.py" ] && [ -e "$src/.s2p2-built" ]; then
        skip "librealsense $rs_version already built into $site"
    else
        run "${pip[@]}" uninstall -y pyrealsense2
        if [ -d "$src/.git" ]; then
            skip "$src already cloned"
        else
            run git clone --depth 1 --branch "$rs_version" https://github.com/IntelRealSense/librealsense.git "$src"
        fi
        cuda=OFF
        [ -x /usr/local/cuda/bin/nvcc ] && cuda=ON
        run cmake -S "$src" -B "$src/build" -DCMAKE_BUILD_TYPE=Release -DFORCE_RSUSB_BACKEND=ON \
            -DBUILD_PYTHON_BINDINGS=ON -DPYTHON_EXECUTABLE="$venv/bin/python" \
            -DPYTHON_INSTALL_DIR="$site/pyrealsense2" -DBUILD_EXAMPLES=OFF -DBUILD_GRAPHICAL_EXAMPLES=OFF \
            -DBUILD_WITH_CUDA="$cuda" -DCMAKE_CUDA_COMPILER=/usr/local/cuda/bin/nvcc
        run cmake --build "$src/build" --parallel "$(nproc)"
        run cmake --install "$src/build"
        run ldconfig
        run touch "$src/.s2p2-built"
    fi
fi

# ---- 5. onnxruntime-gpu --------------------------------------------------------------------------

step "5. onnxruntime-gpu from $ort_index"
# shellcheck disable=SC2016  # $-expressions for Python, not for the shell
check_ort='import sys, onnxruntime as o
want = sys.argv[1]
ok = "CUDAExecutionProvider" in o.get_available_providers() and (not want or o.__version__ == want)
sys.exit(0 if ok else 1)'
if [ -x "$venv/bin/python" ] && "$venv/bin/python" -c "$check_ort" "$ort_version" 2>/dev/null; then
    skip "onnxruntime-gpu ${ort_version:-(any version)} with the CUDA provider is installed"
else
    if [ -x "$venv/bin/python" ] && "$venv/bin/python" -m pip show onnxruntime >/dev/null 2>&1; then
        run "${pip[@]}" uninstall -y onnxruntime   # the CPU build; it shares the module name
    fi
    run "${pip[@]}" install --index-url "$ort_index" "onnxruntime-gpu${ort_version:+==$ort_version}"
fi

# ---- 6. the package and the model ----------------------------------------------------------------

step "6. s2p2-edge from $repo, the model"
run "${pip[@]}" install --no-deps --force-reinstall "$repo"
run install -d -m 0755 "$prefix/models"
for model in i3rs_small.onnx segnet_small.onnx; do  # the planner, and the segmentation serve.toml fuses
    if cmp -s "$repo/s2p2_edge/weights/$model" "$prefix/models/$model"; then
        skip "$prefix/models/$model up to date"
    else
        run install -m 0644 "$repo/s2p2_edge/weights/$model" "$prefix/models/$model"
    fi
done
if [ -e "$prefix/models/i3rs.onnx" ] || [ -L "$prefix/models/i3rs.onnx" ]; then
    skip "$prefix/models/i3rs.onnx exists (your model, or the link to the embedded one)"
else
    run ln -s i3rs_small.onnx "$prefix/models/i3rs.onnx"
fi

# ---- 7. configuration ----------------------------------------------------------------------------

step "7. configuration in $confdir"
install_config() {  # install_config SRC DST: install, but never overwrite local changes
    if [ ! -e "$2" ]; then
        run install -m 0644 "$1" "$2"
    elif cmp -s "$1" "$2"; then
        skip "$2 up to date"
    else
        run install -m 0644 "$1" "$2.dist"
        warn "$2 has local changes: kept it; the shipped version is $2.dist"
    fi
}
run install -d -m 0755 "$confdir" "$confdir/zenoh"
install_config "$here/config/serve.toml" "$confdir/serve.toml"
for f in "$here"/zenoh/*.json5; do
    install_config "$f" "$confdir/zenoh/$(basename "$f")"
done
if [ -d "$confdir/zenoh/certs" ]; then
    skip "$confdir/zenoh/certs exists"
else
    # Keys go here readable by the service only: install -m 0640 -g s2p2 planner.key ...
    run install -d -m 0750 -o root -g "$user" "$confdir/zenoh/certs"
fi

# ---- 8. TensorRT engine cache --------------------------------------------------------------------

step "8. TensorRT engine cache $cachedir"
if [ -d "$cachedir" ]; then
    skip "$cachedir exists"
else
    run install -d -m 0750 -o "$user" -g "$user" "$(dirname "$cachedir")" "$cachedir"
fi

# ---- 9. udev rule --------------------------------------------------------------------------------

step "9. udev rule for RealSense cameras"
if cmp -s "$here/udev/99-s2p2-realsense.rules" "$udev_rule"; then
    skip "$udev_rule up to date"
else
    run install -m 0644 "$here/udev/99-s2p2-realsense.rules" "$udev_rule"
    run udevadm control --reload-rules
    run udevadm trigger --subsystem-match=usb --subsystem-match=video4linux
fi

# ---- 10. systemd unit ----------------------------------------------------------------------------

step "10. systemd unit $unit"
if cmp -s "$here/systemd/s2p2-edge.service" "$unit"; then
    skip "$unit up to date"
else
    run install -m 0644 "$here/systemd/s2p2-edge.service" "$unit"
    run systemctl daemon-reload
fi
if [ "$dry_run" -eq 0 ] && systemctl is-enabled --quiet s2p2-edge.service 2>/dev/null; then
    skip "s2p2-edge.service enabled"
else
    run systemctl enable s2p2-edge.service
fi
if [ "$start" -eq 1 ]; then
    run systemctl restart s2p2-edge.service
fi

# ---- 11. doctor ----------------------------------------------------------------------------------

step "11. s2p2-edge doctor"
cd /   # the service user may not read the directory this was started from
if ! run runuser -u "$user" -- "$venv/bin/s2p2-edge" doctor --no-camera --trt-cache "$cachedir" \
        --model "$prefix/models/i3rs.onnx"; then
    warn "doctor reported failures (above); the service may not run until they are fixed"
fi

say ""
if [ "$dry_run" -eq 1 ]; then
    say "install-jetson.sh --dry-run: done, nothing was changed."
else
    say "installed. Logs: journalctl -u s2p2-edge -f; start: sudo systemctl start s2p2-edge"
fi

# syntax=docker/dockerfile:1
# s2p2-edge serve for NVIDIA Jetson (JetPack 6, L4T R36), built on the board itself (aarch64):
#
#   docker build -f deploy/docker/Dockerfile $(deploy/docker/select-base.sh --build-args) \
#       -t s2p2-edge:jetson .
#   deploy/docker/run.sh            # the docker run that goes with it (GPU, camera, network, volumes)
#
# The build context is the repository root; deploy/docker/Dockerfile.dockerignore keeps the virtual
# environment, git history and training runs out of it.

# The L4T JetPack image matching the board's L4T release (CUDA, cuDNN and TensorRT of that JetPack);
# deploy/docker/select-base.sh reads /etc/nv_tegra_release and prints it. Never "latest": the
# container's CUDA/TensorRT must match the board's driver.
ARG BASE_IMAGE=nvcr.io/nvidia/l4t-jetpack:r36.4.0
FROM ${BASE_IMAGE}

# onnxruntime-gpu for Jetson (TensorRT and CUDA execution providers) is not on PyPI; the Jetson AI Lab
# index has wheels per JetPack and CUDA: jp6/cu126 for JetPack 6.1/6.2 (L4T R36.4), jp6/cu122 for
# JetPack 6.0 (L4T R36.2/R36.3). select-base.sh --ort-index prints the one for this board.
ARG ORT_INDEX_URL=https://pypi.jetson-ai-lab.io/jp6/cu126
# An exact onnxruntime-gpu version from that index (1.23.0 is on jp6/cu126); empty: the newest it has
# (select-base.sh --build-args leaves it empty for cu122).
ARG ORT_VERSION=1.23.0
ARG DEBIAN_FRONTEND=noninteractive

SHELL ["/bin/bash", "-o", "pipefail", "-c"]

# Python 3.10 (Ubuntu 22.04's, as on the board) and libusb, which pyrealsense2 loads at import.
# Not pinned to Debian versions: the base image's L4T apt sources decide them, per release.
# hadolint ignore=DL3008
RUN apt-get update \
    && apt-get install -y --no-install-recommends \
        ca-certificates \
        libusb-1.0-0 \
        python3.10 \
        python3.10-venv \
    && rm -rf /var/lib/apt/lists/*

# A dedicated user; run.sh adds the host's video and plugdev group ids so that it may open the camera.
RUN groupadd --system --gid 10001 s2p2 \
    && useradd --system --uid 10001 --gid s2p2 --groups video,plugdev --home-dir /var/lib/s2p2-edge \
        --create-home --shell /usr/sbin/nologin s2p2

ENV VIRTUAL_ENV=/opt/s2p2-edge/venv
ENV PATH=/opt/s2p2-edge/venv/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    S2P2_TRT_CACHE=/var/cache/s2p2-edge/trt

# Dependencies first (a layer that survives source changes): the runtime's PyPI dependencies
# (pyrealsense2 has aarch64 wheels on PyPI; eclipse-zenoh too), then onnxruntime-gpu from the Jetson
# index. onnxruntime (CPU) is deliberately not installed: it would replace the GPU build's module.
COPY deploy/requirements-jetson.txt /tmp/requirements-jetson.txt
RUN python3.10 -m venv "$VIRTUAL_ENV" \
    && pip install --no-cache-dir -r /tmp/requirements-jetson.txt \
    && pip install --no-cache-dir --index-url "$ORT_INDEX_URL" "onnxruntime-gpu${ORT_VERSION:+==$ORT_VERSION}" \
    && python -c "import onnxruntime as o; p = o.get_available_providers(); print('onnxruntime', o.__version__, p); assert 'CUDAExecutionProvider' in p, 'not a GPU build'" \
    && rm /tmp/requirements-jetson.txt

# The package from this repository, without its dependencies (they are above, onnxruntime-gpu
# standing in for onnxruntime; `pip check` reports that substitution and nothing else).
COPY pyproject.toml README.md /src/
COPY s2p2_edge /src/s2p2_edge
COPY s2p2_edge_train /src/s2p2_edge_train
RUN pip install --no-cache-dir --no-deps /src \
    && rm -rf /src

# The embedded small I3RS as the default model; mount your exported model over
# /opt/s2p2-edge/models/i3rs.onnx (run.sh --models DIR).
COPY s2p2_edge/weights/i3rs_small.onnx /opt/s2p2-edge/models/i3rs_small.onnx
RUN ln -s i3rs_small.onnx /opt/s2p2-edge/models/i3rs.onnx

# The default configuration; run.sh mounts the host's /etc/s2p2-edge over it, read-only.
COPY deploy/config/serve.toml /etc/s2p2-edge/serve.toml
COPY deploy/zenoh/*.json5 /etc/s2p2-edge/zenoh/

# TensorRT builds an engine per model, TensorRT version and GPU on first use (minutes on a Jetson);
# keep it on a volume so that a restarted or updated container loads it in seconds.
RUN install -d -o s2p2 -g s2p2 -m 0750 /var/cache/s2p2-edge/trt
VOLUME ["/var/cache/s2p2-edge/trt"]

# s2p2, by number so that the runtime can check it is not root without reading /etc/passwd.
USER 10001:10001
WORKDIR /var/lib/s2p2-edge

# Arguments given to `docker run IMAGE ...` are appended and override the file
# (e.g. `docker run ... s2p2-edge:jetson --camera realsense:123456789012`).
ENTRYPOINT ["/opt/s2p2-edge/venv/bin/s2p2-edge", "serve", "--config", "/etc/s2p2-edge/serve.toml"]

"""``s2p2-edge doctor``: check that this computer can run ``s2p2-edge serve``, one line per check.

Checks, in order (``--only`` picks some):

============  ==================================================================================
onnxruntime   onnxruntime imports and offers an execution provider the engine uses (TensorRT, CUDA,
              CPU). On a Jetson a build without the GPU providers fails: it is the wrong wheel.
gpu           TensorRT (libnvinfer) and CUDA are present and a CUDA session really starts on the
              model; elsewhere a WARN that inference will run on the CPU.
trt-cache     the TensorRT engine cache (``--trt-cache``, default ``$S2P2_TRT_CACHE`` or
              ``~/.cache/s2p2-edge/tensorrt``) is writable, or can be created.
model         the model (``--model``, default the embedded I3RS) loads with the runtime's metadata and
              graph checks (``s2p2_edge.engine``) and runs once on the CPU provider.
camera        RealSense cameras: name, serial, firmware, USB type (``--serial`` wants that one);
              ``--wait-camera SECONDS`` first waits that long for one to appear (for systemd).
zenoh         a zenoh endpoint (``--connect``, with ``--zenoh-config`` for TLS) accepts a client
              session within ``--zenoh-timeout`` seconds (the line says when the endpoint is plain
              TCP beyond loopback); SKIP without ``--connect``.
zenoh-tls     serve's zenoh endpoints, as its config (``--serve-config``, default
              ``/etc/s2p2-edge/serve.toml``) and the zenoh JSON5 file it names set them: OK when every
              listen and connect endpoint is TLS/QUIC or on loopback, FAIL when one is not (serve
              refuses to start), WARN when ``insecure = true`` allows it; SKIP without a serve config.
jetson        on a Jetson: the L4T release, the board, the power mode (``nvpmodel -q``) and the CPU
              and GPU clocks; SKIP ("not a Jetson") elsewhere.
============  ==================================================================================

Each check prints one line: ``OK``, ``WARN`` (works, but not as it should on the wheelchair),
``FAIL`` (with how to fix it) or ``SKIP`` (not applicable here), the check's name and what was found.
``--json`` prints one JSON object instead.

Required checks: onnxruntime, model, camera (unless ``--no-camera``), trt-cache when TensorRT is
available, gpu on a Jetson, zenoh when ``--connect`` is given, and zenoh-tls when there is a serve
config. Exit code: 0 when every required check passed (WARN counts as passed), 1 when a required check
failed, 2 for a usage error (unknown option, unreadable ``--zenoh-config``, missing ``--serve-config``).
"""

from __future__ import annotations

import ctypes
import os
import re
import subprocess
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from .errors import MissingDependencyError, UsageError
from .planner import FRAME_PLANNERS
from .transport import ZenohOptions
from .weights import DEFAULT_MODEL, model_file

CHECKS = ("onnxruntime", "gpu", "trt-cache", "model", "camera", "zenoh", "zenoh-tls", "jetson")
#: The serve config that zenoh-tls reads when --serve-config is not given (where install-jetson.sh puts it).
DEFAULT_SERVE_CONFIG = Path("/etc/s2p2-edge/serve.toml")
TLS_HINT = (
    "use tls/ endpoints with certificates (deploy/zenoh/planner-tls.json5 with router-tls.json5, "
    "deploy/zenoh/make-certs.sh) or loopback endpoints (tcp/127.0.0.1:7447) for a controller on this computer"
)
EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2

#: Where onnxruntime-gpu for JetPack 6 comes from (deploy/install-jetson.sh uses the same index).
JETSON_ORT_HINT = (
    "install onnxruntime-gpu for JetPack 6 from the Jetson AI Lab index: pip uninstall -y "
    "onnxruntime && pip install --index-url https://pypi.jetson-ai-lab.io/jp6/cu126 onnxruntime-gpu "
    "(deploy/install-jetson.sh does this)"
)
CAMERA_HINT = (
    "plug the camera into a USB 3 port; install the udev rule (deploy/udev/99-s2p2-realsense.rules, "
    "then udevadm control --reload && udevadm trigger) and put the user in the plugdev group; in a "
    "container pass the devices (deploy/docker/run.sh)"
)


@dataclass
class Check:
    name: str
    status: str  # OK, WARN, FAIL or SKIP
    message: str
    fix: str = ""
    required: bool = False
    details: dict = field(default_factory=dict)

    @property
    def failed(self) -> bool:
        return self.required and self.status == "FAIL"

    def line(self) -> str:
        text = f"{self.status:<4} {self.name:<11} {self.message}"
        if self.status == "FAIL" and not self.required:
            text += " (not required)"
        if self.fix and self.status in ("FAIL", "WARN"):
            text += f" | fix: {self.fix}"
        return text


# ---- onnxruntime and the GPU ------------------------------------------------------------------


def check_onnxruntime(on_jetson: bool) -> Check:
    try:
        import onnxruntime as ort
    except ImportError as err:
        fix = JETSON_ORT_HINT if on_jetson else "pip install onnxruntime"
        return Check("onnxruntime", "FAIL", f"onnxruntime does not import ({err})", fix, required=True)
    from .engine import PROVIDERS

    available = list(ort.get_available_providers())
    usable = [name for name, provider in PROVIDERS.items() if provider in available]
    details = {"version": ort.__version__, "available": available, "usable": usable}
    if not usable:
        return Check(
            "onnxruntime",
            "FAIL",
            f"onnxruntime {ort.__version__} offers none of the providers the "
            f"engine uses (it offers {', '.join(available) or 'none'})",
            JETSON_ORT_HINT if on_jetson else "pip install onnxruntime",
            required=True,
            details=details,
        )
    gpu = [n for n in usable if n != "cpu"]
    if on_jetson and not gpu:
        return Check(
            "onnxruntime",
            "FAIL",
            f"onnxruntime {ort.__version__} is a CPU-only build (providers: "
            f"{', '.join(usable)}); on a Jetson the planner needs TensorRT or CUDA",
            JETSON_ORT_HINT,
            required=True,
            details=details,
        )
    return Check(
        "onnxruntime",
        "OK",
        f"onnxruntime {ort.__version__}, providers the engine can use: {', '.join(usable)}",
        required=True,
        details=details,
    )


def tensorrt_version() -> str | None:
    """The version of the TensorRT runtime library (libnvinfer) this process can load, or None."""
    for name in ("libnvinfer.so.10", "libnvinfer.so.8", "libnvinfer.so"):
        try:
            lib = ctypes.CDLL(name)
        except OSError:
            continue
        try:
            v = int(lib.getInferLibVersion())
        except (AttributeError, OSError):
            return "unknown version"
        # TensorRT 10 encodes major*10000 + minor*100 + patch, TensorRT 8 major*1000 + minor*100 + patch.
        major, rest = (v // 10000, v % 10000) if v >= 100000 else (v // 1000, v % 1000)
        return f"{major}.{rest // 100}.{rest % 100}"
    return None


def check_gpu(on_jetson: bool, model: str | None) -> Check:
    model = model_file(model) if model else model  # an embedded model by name: its file
    try:
        import onnxruntime as ort
    except ImportError:
        return Check(
            "gpu",
            "FAIL" if on_jetson else "WARN",
            "not checked: onnxruntime does not import",
            JETSON_ORT_HINT if on_jetson else "",
            required=on_jetson,
        )
    available = set(ort.get_available_providers())
    has_trt = "TensorrtExecutionProvider" in available
    has_cuda = "CUDAExecutionProvider" in available
    if not has_trt and not has_cuda:
        where = "this Jetson" if on_jetson else "this machine"
        return Check(
            "gpu",
            "FAIL" if on_jetson else "WARN",
            f"no GPU: onnxruntime {ort.__version__} offers no TensorRT or CUDA provider on {where}; "
            "models run on the CPU",
            JETSON_ORT_HINT
            if on_jetson
            else "for GPU inference run on a Jetson with onnxruntime-gpu (deploy/install-jetson.sh)",
            required=on_jetson,
            details={"tensorrt": None, "cuda": False},
        )
    problems, found = [], []
    trt = tensorrt_version() if has_trt else None
    if has_trt:
        if trt is None:
            problems.append("the TensorRT provider is built in but libnvinfer does not load")
        else:
            found.append(f"TensorRT {trt}")
    cuda_ok = False
    if has_cuda and model and Path(model).is_file():
        try:
            session = ort.InferenceSession(model, providers=["CUDAExecutionProvider", "CPUExecutionProvider"])
            cuda_ok = session.get_providers()[0] == "CUDAExecutionProvider"
        except Exception as err:  # noqa: BLE001 - onnxruntime raises several types when CUDA libraries are missing
            problems.append(f"a CUDA session failed ({' '.join(str(err).split())[:120]})")
        if not cuda_ok and not problems:
            problems.append(
                "the CUDA provider is built in but a session fell back to the CPU (CUDA/cuDNN libraries missing?)"
            )
        if cuda_ok:
            found.append("CUDA (a session started on the GPU)")
    elif has_cuda:
        found.append("CUDA provider (not started: no model file)")
    details = {"tensorrt": trt, "cuda": cuda_ok}
    if problems:
        return Check(
            "gpu",
            "FAIL" if on_jetson else "WARN",
            "; ".join(problems),
            "use the onnxruntime-gpu wheel built for this JetPack (deploy/install-jetson.sh) and the "
            "nvidia container runtime (--runtime nvidia)",
            required=on_jetson,
            details=details,
        )
    return Check("gpu", "OK", ", ".join(found), required=on_jetson, details=details)


def check_trt_cache(path: Path, tensorrt_available: bool) -> Check:
    """Whether the engine cache can be written (without leaving anything behind)."""
    details = {"path": str(path)}
    if path.exists() and not path.is_dir():
        ok, message = False, f"TensorRT cache {path} exists and is not a directory"
    elif path.is_dir():
        try:
            with tempfile.NamedTemporaryFile(dir=path, prefix=".doctor-"):
                pass
            ok, message = True, f"TensorRT cache {path} is writable"
        except OSError as err:
            ok, message = False, f"TensorRT cache {path} is not writable ({err.strerror})"
    else:
        parent = path.parent
        while not parent.exists() and parent != parent.parent:
            parent = parent.parent
        ok = os.access(parent, os.W_OK | os.X_OK)
        message = (
            f"TensorRT cache {path} does not exist yet; it will be created (under {parent})"
            if ok
            else f"TensorRT cache {path} does not exist and {parent} is not writable"
        )
    if ok:
        return Check(
            "trt-cache",
            "OK",
            message + ("" if tensorrt_available else " (unused here: no TensorRT)"),
            required=tensorrt_available,
            details=details,
        )
    fix = (
        f"create it for the service user: install -d -o s2p2 -g s2p2 {path} (a volume in the container: "
        "deploy/docker/run.sh), or set S2P2_TRT_CACHE / --trt-cache"
    )
    if not tensorrt_available:
        return Check("trt-cache", "WARN", message + " (unused here: no TensorRT)", fix, details=details)
    return Check("trt-cache", "FAIL", message, fix, required=True, details=details)


# ---- the model --------------------------------------------------------------------------------


def check_model(model: str) -> Check:
    if FRAME_PLANNERS.get(model) is not None:
        return Check(
            "model",
            "OK",
            f"{model} is a classical planner: nothing to load",
            required=True,
            details={"model": model, "kind": "classical"},
        )
    from .engine import EngineConfig, InferenceEngine
    from .model_meta import ModelError

    try:
        engine = InferenceEngine(model, EngineConfig(providers=("cpu",), warmup_runs=1))
        t0 = time.perf_counter()
        engine.warmup()
        ms = (time.perf_counter() - t0) * 1e3
    except ModelError as err:
        return Check(
            "model",
            "FAIL",
            str(err),
            "export the model with s2p2-edge export (it writes the s2p2.* "
            "metadata the runtime checks) and point --model / serve.toml's model at it",
            required=True,
            details={"model": model},
        )
    except Exception as err:  # noqa: BLE001 - a graph that loads but does not run
        return Check(
            "model",
            "FAIL",
            f"{model} loads but does not run: {' '.join(str(err).split())[:160]}",
            "re-export the model with this s2p2-edge version",
            required=True,
            details={"model": model},
        )
    meta = engine.meta
    if not meta.plans:
        return Check(
            "model",
            "FAIL",
            f"{model} is a {meta.kind} model: it segments, it does not plan",
            "give serve an E3RS or I3RS model as --model, and this one as --seg-model",
            required=True,
            details={"model": model, "kind": meta.kind},
        )
    shown = model if str(engine.path) == str(model) else f"{model} ({engine.path})"  # an embedded model's file
    details = {
        "model": model,
        "file": str(engine.path),
        "kind": meta.kind,
        "input": [meta.input_height, meta.input_width],
        "precision": meta.precision,
        "nodes": meta.nodes,
        "digest": engine.digest[:16],
        "package_version": meta.raw.get("package_version", ""),
        "cpu_run_ms": round(ms, 1),
    }
    return Check(
        "model",
        "OK",
        f"{shown}: {meta.kind}, {meta.input_height}x{meta.input_width}, {meta.precision}, "
        f"{meta.nodes} nodes, metadata and graph checked, one CPU run took {ms:.0f} ms",
        required=True,
        details=details,
    )


# ---- the camera -------------------------------------------------------------------------------


def _info(rs, device, what: str) -> str | None:
    key = getattr(rs.camera_info, what, None)
    try:
        if key is not None and device.supports(key):
            return device.get_info(key)
    except RuntimeError:
        pass
    return None


def list_cameras(rs) -> list[dict]:
    cameras = []
    for device in rs.context().query_devices():
        cameras.append(
            {
                k: _info(rs, device, k)
                for k in (
                    "name",
                    "serial_number",
                    "firmware_version",
                    "recommended_firmware_version",
                    "usb_type_descriptor",
                    "physical_port",
                )
            }
        )
    return cameras


def _version(text: str | None) -> tuple[int, ...]:
    return tuple(int(x) for x in re.findall(r"\d+", text or ""))


def check_camera(required: bool, serial: str | None = None, wait_s: float = 0.0, rs=None) -> Check:
    if rs is None:
        from .sources.realsense._sdk import import_pyrealsense2

        try:
            rs = import_pyrealsense2()
        except MissingDependencyError as err:
            return Check(
                "camera",
                "FAIL",
                str(err),
                "pip install pyrealsense2 (or build librealsense with its "
                "Python bindings: deploy/install-jetson.sh --build-librealsense)",
                required=required,
            )
    deadline = time.monotonic() + max(0.0, wait_s)
    while True:
        try:
            cameras = list_cameras(rs)
        except RuntimeError as err:
            return Check(
                "camera",
                "FAIL",
                f"cannot list RealSense cameras: {' '.join(str(err).split())}",
                CAMERA_HINT,
                required=required,
            )
        wanted = [c for c in cameras if serial is None or c["serial_number"] == serial]
        if wanted or time.monotonic() >= deadline:
            break
        time.sleep(0.5)
    details = {"cameras": cameras, "waited_s": wait_s}
    waited = f" within {wait_s:g} s" if wait_s > 0 else ""
    if not wanted:
        if cameras:
            found = ", ".join(f"{c['name']} {c['serial_number']}" for c in cameras)
            message = f"no RealSense camera with serial {serial}{waited}; found {found}"
            fix = 'set camera = "realsense:SERIAL" in serve.toml to one of these, or plug in the right camera'
        else:
            message = f"no RealSense camera found{waited}"
            fix = CAMERA_HINT
        return Check(
            "camera",
            "FAIL" if required else "WARN",
            message + ("" if required else " (--no-camera)"),
            fix,
            required=required,
            details=details,
        )
    notes, parts = [], []
    for c in wanted:
        parts.append(
            f"{c['name']} serial {c['serial_number']} firmware {c['firmware_version']}"
            + (f" on USB {c['usb_type_descriptor']}" if c["usb_type_descriptor"] else "")
        )
        if c["usb_type_descriptor"] and _version(c["usb_type_descriptor"])[:1] < (3,):
            notes.append(
                f"{c['serial_number']} runs on USB {c['usb_type_descriptor']}: 640x480 colour and depth at "
                "30 fps need USB 3"
            )
        rec = c["recommended_firmware_version"]
        if rec and c["firmware_version"] and _version(c["firmware_version"]) < _version(rec):
            notes.append(f"{c['serial_number']} has firmware {c['firmware_version']}, older than the recommended {rec}")
    message = "; ".join(parts)
    if notes:
        return Check(
            "camera",
            "WARN",
            message + "; " + "; ".join(notes),
            "use a USB 3 port and cable; update the firmware with rs-fw-update",
            required=required,
            details=details,
        )
    return Check("camera", "OK", message, required=required, details=details)


# ---- zenoh ------------------------------------------------------------------------------------


def check_zenoh(connect: list[str], config_file: Path | None, timeout_s: float) -> Check:
    if not connect and config_file is None:
        return Check("zenoh", "SKIP", "no endpoint to check (give --connect ENDPOINT)")
    # insecure: a short probe session that sends nothing; plain endpoints are reported, not refused.
    options = ZenohOptions(mode="client", connect=list(connect), config_file=config_file, insecure=True)
    config = options.to_config()  # a UsageError (exit 2) for an unreadable --zenoh-config
    plain = options.insecure_endpoints()
    target = ", ".join(connect) or f"the endpoints of {config_file}"
    result: dict = {}

    def attempt():
        import zenoh

        try:
            session = zenoh.open(config)
        except Exception as err:  # noqa: BLE001 - zenoh raises its own error type
            # zenoh appends the Rust source location ("at /root/.cargo/.../orchestrator.rs:447."): drop it
            result["error"] = re.sub(r"\s+at \S+\.rs:\d+\.?", "", " ".join(str(err).split())).strip()
            return
        result["zid"] = str(session.info.zid())
        result["routers"] = [str(z) for z in session.info.routers_zid()]
        session.close()

    t0 = time.monotonic()
    worker = threading.Thread(target=attempt, daemon=True)
    worker.start()
    worker.join(timeout_s)
    elapsed = time.monotonic() - t0
    details = {
        "endpoints": list(connect),
        "config_file": str(config_file) if config_file else None,
        "seconds": round(elapsed, 2),
        "secure": not plain,
        "insecure_endpoints": plain,
    }
    fix = (
        "check that the planner or router runs and listens there (serve's listen, or the router's "
        "listen endpoints), the address and port, a firewall, and for tls/ the certificates in --zenoh-config"
    )
    if worker.is_alive():
        return Check(
            "zenoh", "FAIL", f"no zenoh session to {target} within {timeout_s:g} s", fix, required=True, details=details
        )
    if "error" in result:
        return Check(
            "zenoh", "FAIL", f"cannot connect to {target}: {result['error'][:200]}", fix, required=True, details=details
        )
    details.update(result)
    return Check(
        "zenoh",
        "OK",
        f"connected to {target} in {elapsed:.2f} s as a client"
        + (f" (router {result['routers'][0]})" if result.get("routers") else "")
        + (f"; not secure: {', '.join(plain)} is plain beyond loopback" if plain else ""),
        required=True,
        details=details,
    )


def serve_zenoh_options(serve_config: Path) -> ZenohOptions:
    """The ZenohOptions serve builds from the TOML file ``serve_config`` (every key checked as serve checks it;
    whether its endpoints are secure is the caller's to judge); a UsageError for a missing or invalid file."""
    from .serve.options import SERVE_OPTIONS
    from .session_options import zenoh_from

    return zenoh_from(SERVE_OPTIONS.resolve(serve_config), check_secure=False)


def check_zenoh_tls(serve_config: Path | None) -> Check:
    """Whether serve, configured by ``serve_config`` (None: DEFAULT_SERVE_CONFIG if it exists), reaches
    beyond loopback only over TLS/QUIC."""

    path = serve_config if serve_config is not None else DEFAULT_SERVE_CONFIG
    if not path.exists():
        if serve_config is not None:  # doctor's own option: a usage error, as an unreadable --zenoh-config
            raise UsageError(f"--serve-config {path} does not exist")
        return Check("zenoh-tls", "SKIP", f"no serve config to check ({path} does not exist; give --serve-config FILE)")
    details: dict = {"serve_config": str(path)}
    try:
        options = serve_zenoh_options(path)
        endpoints = options.endpoints()
        plain = options.insecure_endpoints()
    except UsageError as err:
        return Check(
            "zenoh-tls",
            "FAIL",
            f"serve cannot start with {path}: {err}",
            "fix the file (s2p2-edge serve --config FILE shows the same error)",
            required=True,
            details=details,
        )
    details.update(
        endpoints=endpoints,
        insecure_endpoints=plain,
        insecure=options.insecure,
        config_file=str(options.config_file) if options.config_file else None,
    )
    listed = "; ".join(f"{key} {', '.join(found)}" for key, found in endpoints.items() if found) or "no endpoints"
    if not plain:
        return Check(
            "zenoh-tls", "OK", f"serve's zenoh endpoints are TLS or loopback ({listed})", required=True, details=details
        )
    what = (
        f"plain endpoints beyond loopback ({', '.join(plain)}): any host that reaches them can set goals and "
        "publish paths"
    )
    if options.insecure:
        return Check(
            "zenoh-tls",
            "WARN",
            f"insecure = true in {path}: {what}",
            TLS_HINT + ", then remove insecure",
            required=True,
            details=details,
        )
    return Check(
        "zenoh-tls", "FAIL", f"serve will refuse to start with {path}: {what}", TLS_HINT, required=True, details=details
    )


# ---- the Jetson -------------------------------------------------------------------------------


def read_l4t_release(path: Path) -> tuple[int, int, int] | None:
    """(major, minor, patch) from an /etc/nv_tegra_release such as '# R36 (release), REVISION: 3.0, ...'."""
    try:
        text = path.read_text(errors="replace")
    except OSError:
        return None
    m = re.search(r"#\s*R(\d+)\s*\(release\),\s*REVISION:\s*(\d+)\.(\d+)", text)
    return (int(m[1]), int(m[2]), int(m[3])) if m else None


def is_jetson(root: Path = Path("/")) -> bool:
    if (root / "etc/nv_tegra_release").is_file():
        return True
    try:
        return b"nvidia,tegra" in (root / "proc/device-tree/compatible").read_bytes()
    except OSError:
        return False


def _read(path: Path) -> str | None:
    try:
        return path.read_text().strip().rstrip("\x00")
    except OSError:
        return None


def power_mode(root: Path = Path("/")) -> str | None:
    """The nvpmodel power mode by name (nvpmodel -q), else by number from nvpmodel's status file."""
    if root == Path("/"):
        try:
            out = subprocess.run(["nvpmodel", "-q"], capture_output=True, text=True, timeout=5).stdout
            m = re.search(r"NV Power Mode:\s*(\S+)", out)
            if m:
                return m[1]
        except (OSError, subprocess.SubprocessError):
            pass
    status = _read(root / "var/lib/nvpmodel/status")
    m = re.search(r"pmode:(\d+)", status or "")
    return f"id {int(m[1])}" if m else None


def clocks(root: Path = Path("/")) -> dict:
    cpus = sorted((root / "sys/devices/system/cpu").glob("cpu[0-9]*/cpufreq"))
    cur = [int(v) // 1000 for v in (_read(c / "scaling_cur_freq") for c in cpus) if v and v.isdigit()]
    top = [int(v) // 1000 for v in (_read(c / "scaling_max_freq") for c in cpus) if v and v.isdigit()]
    governors = sorted({g for g in (_read(c / "scaling_governor") for c in cpus) if g})
    gpu = {}
    for dev in sorted((root / "sys/class/devfreq").glob("*")):
        if any(tag in dev.name for tag in ("gpu", "ga10b", "gv11b", "gp10b")):
            now, high = _read(dev / "cur_freq"), _read(dev / "max_freq")
            if now and now.isdigit():
                gpu = {
                    "cur_mhz": int(now) // 1_000_000,
                    "max_mhz": int(high) // 1_000_000 if high and high.isdigit() else None,
                    "governor": _read(dev / "governor"),
                }
            break
    return {"cpu_cur_mhz": cur, "cpu_max_mhz": top, "cpu_governors": governors, "gpu": gpu}


def check_jetson(root: Path = Path("/")) -> Check:
    if not is_jetson(root):
        return Check("jetson", "SKIP", "not a Jetson (no /etc/nv_tegra_release)")
    release = read_l4t_release(root / "etc/nv_tegra_release")
    board = _read(root / "proc/device-tree/model") or "unknown board"
    mode = power_mode(root)
    c = clocks(root)
    parts = [
        f"{board}",
        f"L4T {'.'.join(map(str, release))}" if release else "L4T release unreadable",
        f"power mode {mode}" if mode else "power mode unreadable",
    ]
    if c["cpu_cur_mhz"]:
        parts.append(
            f"{len(c['cpu_cur_mhz'])} CPUs at {min(c['cpu_cur_mhz'])}-{max(c['cpu_cur_mhz'])} MHz"
            + (f" of {max(c['cpu_max_mhz'])}" if c["cpu_max_mhz"] else "")
            + (f" ({'/'.join(c['cpu_governors'])})" if c["cpu_governors"] else "")
        )
    if c["gpu"]:
        gpu = c["gpu"]
        parts.append(f"GPU at {gpu['cur_mhz']} MHz" + (f" of {gpu['max_mhz']}" if gpu["max_mhz"] else ""))
    details = {"release": list(release) if release else None, "board": board, "power_mode": mode, **c}
    message = ", ".join(parts)
    notes = []
    if release and release[0] != 36:
        notes.append(f"L4T R{release[0]} is not JetPack 6 (R36), which this deployment targets")
    if mode is None or not c["cpu_cur_mhz"]:
        notes.append("power mode or clocks unreadable")
    if notes:
        return Check(
            "jetson",
            "WARN",
            message + "; " + "; ".join(notes),
            "run on the host (or mount /sys read-only in the container); for the lowest latency: "
            "sudo nvpmodel -m 0 && sudo jetson_clocks",
            details=details,
        )
    return Check("jetson", "OK", message, details=details)


# ---- the command ------------------------------------------------------------------------------


@dataclass(frozen=True)
class DoctorOptions:
    """What ``s2p2-edge doctor`` checks: ``only`` (None: every check of :data:`CHECKS`), the model, the
    TensorRT cache, the camera (required unless ``camera_required`` is false; ``serial``, waited for up to
    ``wait_camera_s``), zenoh endpoints that must accept a session, and serve's config for zenoh-tls."""

    model: str = DEFAULT_MODEL
    trt_cache: Path = Path("~/.cache/s2p2-edge/tensorrt").expanduser()
    camera_required: bool = True
    serial: str | None = None
    wait_camera_s: float = 0.0
    connect: tuple[str, ...] = ()
    zenoh_config: Path | None = None
    zenoh_timeout_s: float = 5.0
    serve_config: Path | None = None
    only: tuple[str, ...] | None = None


def run_checks(options: DoctorOptions) -> list[Check]:
    only = set(options.only or CHECKS)
    on_jetson = is_jetson()
    checks: list[Check] = []
    if "onnxruntime" in only:
        checks.append(check_onnxruntime(on_jetson))
    if "gpu" in only:
        checks.append(check_gpu(on_jetson, options.model))
    if "trt-cache" in only:
        try:
            import onnxruntime as ort

            has_trt = "TensorrtExecutionProvider" in ort.get_available_providers()
        except ImportError:
            has_trt = False
        checks.append(check_trt_cache(Path(options.trt_cache), has_trt))
    if "model" in only:
        checks.append(check_model(options.model))
    if "camera" in only:
        checks.append(check_camera(options.camera_required, options.serial, options.wait_camera_s))
    if "zenoh" in only:
        checks.append(check_zenoh(list(options.connect), options.zenoh_config, options.zenoh_timeout_s))
    if "zenoh-tls" in only:
        checks.append(check_zenoh_tls(options.serve_config))
    if "jetson" in only:
        checks.append(check_jetson())
    return checks


def exit_code(checks: list[Check]) -> int:
    return EXIT_FAILED if any(c.failed for c in checks) else EXIT_OK

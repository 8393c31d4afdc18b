"""``s2p2-edge doctor``: its arguments and its output; the checks are :mod:`s2p2_edge.doctor`'s."""

from __future__ import annotations

import json
import sys
from dataclasses import asdict
from pathlib import Path

from ..doctor import CHECKS, DEFAULT_SERVE_CONFIG, EXIT_OK, DoctorOptions, exit_code, run_checks
from ..planner import FRAME_PLANNERS
from ..weights import DEFAULT_MODEL


def _check_names(text: str) -> list[str]:
    import argparse

    names = [n.strip() for n in text.split(",") if n.strip()]
    unknown = [n for n in names if n not in CHECKS]
    if unknown or not names:
        raise argparse.ArgumentTypeError(
            f"unknown check(s) {', '.join(unknown) or '(none)'}; choose from {', '.join(CHECKS)}"
        )
    return names


def _seconds(text: str) -> float:
    import argparse

    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seconds, got '{text}'") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected seconds >= 0, got {value:g}")
    return value


def _default_trt_cache() -> str:
    from ..engine import EngineConfig

    return str(EngineConfig().trt_cache_dir)


def add_parser(sub):
    import argparse

    p = sub.add_parser(
        "doctor",
        help="check that this computer can run serve (providers, GPU, model, camera, zenoh, Jetson)",
        description="Check the execution providers, GPU, TensorRT cache, model, RealSense camera, a zenoh "
        "endpoint and the Jetson's power mode and clocks; one line per check (OK, WARN, FAIL with "
        "the fix, SKIP).",
        epilog="Required checks: onnxruntime, model, camera (unless --no-camera), trt-cache when TensorRT is "
        "available, gpu on a Jetson, zenoh with --connect, zenoh-tls with a serve config. Exit code: 0 every "
        "required check passed, 1 a required check failed, 2 usage error.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--model",
        default=DEFAULT_MODEL,
        help="the .onnx to load, an embedded model (i3rs, e3rs) or a planner on the frame's costmap "
        f"({', '.join(FRAME_PLANNERS.names())}) (default: the embedded I3RS)",
    )
    p.add_argument(
        "--trt-cache",
        default=_default_trt_cache(),
        metavar="PATH",
        help="the TensorRT engine cache directory (default: $S2P2_TRT_CACHE or %(default)s)",
    )
    p.add_argument("--no-camera", action="store_true", help="a missing camera is a warning, not a failure")
    p.add_argument("--serial", help="the RealSense camera that must be there (default: any)")
    p.add_argument(
        "--wait-camera",
        type=_seconds,
        metavar="SECONDS",
        help="wait up to this long for the camera first (for systemd's ExecStartPre)",
    )
    p.add_argument(
        "--connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="a zenoh endpoint that must accept a client session, e.g. tcp/127.0.0.1:7447",
    )
    p.add_argument(
        "--zenoh-config",
        type=Path,
        metavar="FILE",
        help="a zenoh JSON5 config for that session (TLS certificates, endpoints)",
    )
    p.add_argument(
        "--zenoh-timeout",
        type=_seconds,
        default=5.0,
        metavar="SECONDS",
        help="how long to wait for the zenoh session (default: %(default)s)",
    )
    p.add_argument(
        "--serve-config",
        type=Path,
        metavar="FILE",
        help=f"serve's TOML config for the zenoh-tls check (default: {DEFAULT_SERVE_CONFIG} if it exists)",
    )
    p.add_argument(
        "--only",
        type=_check_names,
        metavar="CHECKS",
        help=f"comma-separated checks to run, from {', '.join(CHECKS)} (default: all)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object instead of lines")
    return p


def options_from_args(args) -> DoctorOptions:
    return DoctorOptions(
        model=args.model,
        trt_cache=Path(args.trt_cache),
        camera_required=not args.no_camera,
        serial=args.serial,
        wait_camera_s=args.wait_camera or 0.0,
        connect=tuple(args.connect),
        zenoh_config=args.zenoh_config,
        zenoh_timeout_s=args.zenoh_timeout,
        serve_config=args.serve_config,
        only=tuple(args.only) if args.only else None,
    )


def run(args) -> int:
    checks = run_checks(options_from_args(args))
    code = exit_code(checks)
    if args.json:
        print(
            json.dumps(
                {"exit_code": code, "ok": code == EXIT_OK, "checks": [asdict(c) for c in checks]}, indent=2, default=str
            )
        )
        return code
    for check in checks:
        print(check.line(), flush=True)
    failed = [c.name for c in checks if c.failed]
    print(f"doctor: {'required checks failed: ' + ', '.join(failed) if failed else 'all required checks passed'}")
    return code


if __name__ == "__main__":  # the same as `s2p2-edge doctor ...`
    from . import main

    sys.exit(main(["doctor", *sys.argv[1:]]))

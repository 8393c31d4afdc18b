"""``s2p2-edge doctor``: its checks one by one, and the command as a whole on this machine.

This machine has no camera and no GPU, and is not a Jetson: doctor must say so and exit 1, and with
--no-camera exit 0 (the CPU provider and the embedded model are fine). Where a machine does have a
camera or a GPU build of onnxruntime, the assertions that depend on it are skipped.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time
import types
from pathlib import Path

import pytest

from s2p2_edge import doctor
from s2p2_edge.cli import doctor as doctor_cli

REPO = Path(__file__).resolve().parents[1]


def _gpu_onnxruntime() -> bool:
    import onnxruntime as ort

    return bool({"CUDAExecutionProvider", "TensorrtExecutionProvider"} & set(ort.get_available_providers()))


def _cameras_here() -> int:
    try:
        import pyrealsense2 as rs
    except ImportError:
        return 0
    return len(list(rs.context().query_devices()))


def run_cli(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    """The real command line, ``s2p2-edge doctor``."""
    return subprocess.run(
        [sys.executable, "-m", "s2p2_edge", "doctor", *args], capture_output=True, text=True, timeout=timeout, cwd=REPO
    )


# ---- the command on this machine ---------------------------------------------------------------


def test_cli_on_this_machine_says_no_camera_and_no_gpu_and_exits_1():
    if _cameras_here():
        pytest.skip("a RealSense camera is connected here")
    result = run_cli()
    lines = result.stdout.splitlines()
    assert result.returncode == 1, result.stdout + result.stderr
    by_name = {line.split()[1]: line for line in lines if line.split()[:1] in (["OK"], ["WARN"], ["FAIL"], ["SKIP"])}
    assert set(by_name) == set(doctor.CHECKS)
    assert by_name["camera"].startswith("FAIL") and "no RealSense camera found" in by_name["camera"]
    assert "fix:" in by_name["camera"] and "udev" in by_name["camera"]
    if not _gpu_onnxruntime():
        assert by_name["gpu"].startswith("WARN") and "no GPU" in by_name["gpu"]
    assert by_name["onnxruntime"].startswith("OK")
    assert by_name["model"].startswith("OK") and "i3rs" in by_name["model"]
    if not doctor.is_jetson():
        assert by_name["jetson"] == "SKIP jetson      not a Jetson (no /etc/nv_tegra_release)"
    assert lines[-1] == "doctor: required checks failed: camera"


def test_cli_no_camera_exits_0():
    result = run_cli("--no-camera")
    assert result.returncode == 0, result.stdout + result.stderr
    assert "OK   model" in result.stdout and "OK   onnxruntime" in result.stdout
    assert "cpu" in result.stdout
    assert result.stdout.splitlines()[-1] == "doctor: all required checks passed"


def test_cli_json():
    result = run_cli("--no-camera", "--json", "--only", "onnxruntime,model,camera,jetson")
    data = json.loads(result.stdout)
    assert result.returncode == 0 and data["exit_code"] == 0 and data["ok"] is True
    assert [c["name"] for c in data["checks"]] == ["onnxruntime", "model", "camera", "jetson"]
    model = data["checks"][1]
    assert model["status"] == "OK" and model["details"]["kind"] == "i3rs" and model["required"] is True
    assert "cpu" in data["checks"][0]["details"]["usable"]


def test_cli_usage_errors_exit_2(tmp_path):
    result = run_cli("--only", "bogus")
    assert result.returncode == 2 and "unknown check" in result.stderr
    assert run_cli("--wait-camera", "-1").returncode == 2
    result = run_cli("--only", "zenoh", "--zenoh-config", str(tmp_path / "missing.json5"))
    assert result.returncode == 2 and "cannot read zenoh config" in result.stderr


def test_help_documents_the_exit_codes():
    result = run_cli("--help")
    assert result.returncode == 0
    text = " ".join(result.stdout.split())
    assert "0 every required check passed" in text and "1 a required check failed" in text and "2 usage" in text
    assert "--wait-camera" in text and "--no-camera" in text and "--json" in text


def test_parser_plugs_into_the_main_cli_pattern():
    """add_parser/run as every other subcommand: registering it is one line in s2p2_edge/cli/__init__.py."""
    from s2p2_edge.cli import _Parser

    parser = _Parser(prog="s2p2-edge")
    sub = parser.add_subparsers(dest="command", parser_class=_Parser)
    doctor_cli.add_parser(sub).set_defaults(run=doctor_cli.run)
    args = parser.parse_args(["doctor", "--no-camera", "--connect", "tcp/127.0.0.1:7447", "--trt-cache", "/x"])
    assert args.run is doctor_cli.run and args.connect == ["tcp/127.0.0.1:7447"] and args.trt_cache == "/x"


# ---- the checks, one by one --------------------------------------------------------------------


def test_model_check_accepts_the_embedded_model_and_refuses_others(tmp_path):
    ok = doctor.check_model(doctor.DEFAULT_MODEL)
    assert ok.status == "OK" and ok.details["kind"] == "i3rs" and ok.details["input"] == [128, 192]
    assert doctor.check_model("astar").status == "OK"
    missing = doctor.check_model(str(tmp_path / "none.onnx"))
    assert missing.status == "FAIL" and missing.failed and "does not exist" in missing.message
    corrupt = tmp_path / "bad.onnx"
    corrupt.write_bytes(b"not an onnx file")
    bad = doctor.check_model(str(corrupt))
    assert bad.status == "FAIL" and "s2p2-edge export" in bad.fix


def test_onnxruntime_and_gpu_checks_here():
    ort = doctor.check_onnxruntime(on_jetson=False)
    assert ort.status == "OK" and ort.required and "cpu" in ort.details["usable"]
    if _gpu_onnxruntime():
        pytest.skip("this onnxruntime has GPU providers")
    gpu = doctor.check_gpu(on_jetson=False, model=doctor.DEFAULT_MODEL)
    assert gpu.status == "WARN" and not gpu.required and "no GPU" in gpu.message
    # On a Jetson the same CPU-only build is the wrong wheel: a required failure, with the fix.
    assert doctor.check_onnxruntime(on_jetson=True).failed
    on_jetson = doctor.check_gpu(on_jetson=True, model=doctor.DEFAULT_MODEL)
    assert on_jetson.failed and "jetson-ai-lab" in on_jetson.fix


def test_trt_cache_check(tmp_path):
    assert doctor.check_trt_cache(tmp_path, True).status == "OK"
    assert list(tmp_path.iterdir()) == [], "the check left a file behind"
    later = doctor.check_trt_cache(tmp_path / "a" / "b", True)
    assert later.status == "OK" and "will be created" in later.message and not (tmp_path / "a").exists()
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert doctor.check_trt_cache(blocker, True).failed
    unused = doctor.check_trt_cache(blocker, False)
    assert unused.status == "WARN" and not unused.failed


class FakeDevice:
    def __init__(self, **info):
        self.info = info

    def supports(self, key):
        return key in self.info

    def get_info(self, key):
        return self.info[key]


def fake_rs(devices_over_time):
    """A stand-in for pyrealsense2 whose context lists ``devices_over_time[i]`` on the i-th query."""
    calls = {"n": 0}
    camera_info = types.SimpleNamespace(
        **{
            k: k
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

    class Context:
        def query_devices(self):
            i = min(calls["n"], len(devices_over_time) - 1)
            calls["n"] += 1
            return devices_over_time[i]

    return types.SimpleNamespace(context=Context, camera_info=camera_info), calls


D435 = dict(
    name="Intel RealSense D435",
    serial_number="123456789012",
    firmware_version="5.16.0.1",
    recommended_firmware_version="5.16.0.1",
    usb_type_descriptor="3.2",
)


def test_camera_check_reports_name_serial_and_firmware():
    rs, _ = fake_rs([[FakeDevice(**D435)]])
    check = doctor.check_camera(True, rs=rs)
    assert check.status == "OK"
    assert check.message == "Intel RealSense D435 serial 123456789012 firmware 5.16.0.1 on USB 3.2"


def test_camera_check_warns_about_usb2_and_old_firmware_and_wrong_serial():
    rs, _ = fake_rs([[FakeDevice(**{**D435, "usb_type_descriptor": "2.1", "firmware_version": "5.12.7.100"})]])
    check = doctor.check_camera(True, rs=rs)
    assert check.status == "WARN" and "USB 2.1" in check.message and "older than the recommended" in check.message
    rs, _ = fake_rs([[FakeDevice(**D435)]])
    wrong = doctor.check_camera(True, serial="999", rs=rs)
    assert wrong.failed and "no RealSense camera with serial 999" in wrong.message and "123456789012" in wrong.message


def test_wait_camera_returns_when_the_camera_appears():
    rs, calls = fake_rs([[], [], [FakeDevice(**D435)]])
    t0 = time.monotonic()
    check = doctor.check_camera(True, wait_s=5, rs=rs)
    assert check.status == "OK" and calls["n"] == 3 and time.monotonic() - t0 < 3


def test_wait_camera_gives_up_after_its_timeout():
    rs, _ = fake_rs([[]])
    t0 = time.monotonic()
    check = doctor.check_camera(True, wait_s=0.6, rs=rs)
    assert check.failed and "within 0.6 s" in check.message and 0.5 < time.monotonic() - t0 < 2.5
    relaxed = doctor.check_camera(False, rs=rs)
    assert relaxed.status == "WARN" and not relaxed.failed and "--no-camera" in relaxed.message


def test_camera_check_without_pyrealsense2(monkeypatch):
    monkeypatch.setitem(sys.modules, "pyrealsense2", None)  # import pyrealsense2 raises ImportError
    check = doctor.check_camera(True)
    assert check.failed and "pyrealsense2" in check.message and "pip install pyrealsense2" in check.fix


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_zenoh_check():
    import zenoh

    assert doctor.check_zenoh([], None, 1.0).status == "SKIP"
    port = _free_port()
    closed = doctor.check_zenoh([f"tcp/127.0.0.1:{port}"], None, 3.0)
    assert closed.failed and "cannot connect" in closed.message and ".rs:" not in closed.message
    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    listener = zenoh.open(config)
    try:
        ok = doctor.check_zenoh([f"tcp/127.0.0.1:{port}"], None, 3.0)
    finally:
        listener.close()
    assert ok.status == "OK" and ok.required, ok.message


def _fake_jetson(
    root: Path,
    release: str = "# R36 (release), REVISION: 3.0, GCID: 36191598, BOARD: generic, "
    "EABI: aarch64, DATE: Mon May  6 17:34:21 UTC 2024",
) -> Path:
    (root / "etc").mkdir(parents=True)
    (root / "etc/nv_tegra_release").write_text(release + "\n")
    (root / "proc/device-tree").mkdir(parents=True)
    (root / "proc/device-tree/model").write_bytes(b"NVIDIA Jetson AGX Orin Developer Kit\x00")
    (root / "var/lib/nvpmodel").mkdir(parents=True)
    (root / "var/lib/nvpmodel/status").write_text("pmode:0000 fmode:quiet\n")
    for i, mhz in enumerate((729, 2201)):
        freq = root / f"sys/devices/system/cpu/cpu{i}/cpufreq"
        freq.mkdir(parents=True)
        (freq / "scaling_cur_freq").write_text(f"{mhz * 1000}\n")
        (freq / "scaling_max_freq").write_text("2201600\n")
        (freq / "scaling_governor").write_text("schedutil\n")
    gpu = root / "sys/class/devfreq/17000000.gpu"
    gpu.mkdir(parents=True)
    (gpu / "cur_freq").write_text("306000000\n")
    (gpu / "max_freq").write_text("1300500000\n")
    return root


def test_jetson_check_on_a_fake_board(tmp_path):
    check = doctor.check_jetson(_fake_jetson(tmp_path / "orin"))
    assert check.status == "OK", check.message
    assert check.message == (
        "NVIDIA Jetson AGX Orin Developer Kit, L4T 36.3.0, power mode id 0, 2 CPUs at "
        "729-2201 MHz of 2201 (schedutil), GPU at 306 MHz of 1300"
    )
    old = doctor.check_jetson(_fake_jetson(tmp_path / "xavier", "# R35 (release), REVISION: 4.1, GCID: 1"))
    assert old.status == "WARN" and "not JetPack 6" in old.message


def test_jetson_check_elsewhere(tmp_path):
    check = doctor.check_jetson(tmp_path)
    assert check.status == "SKIP" and check.message.startswith("not a Jetson") and not check.failed


def test_read_l4t_release(tmp_path):
    f = tmp_path / "nv_tegra_release"
    f.write_text("# R36 (release), REVISION: 4.3, GCID: 38968081, BOARD: generic, EABI: aarch64\n")
    assert doctor.read_l4t_release(f) == (36, 4, 3)
    f.write_text("garbage\n")
    assert doctor.read_l4t_release(f) is None
    assert doctor.read_l4t_release(tmp_path / "missing") is None


def test_exit_code_counts_only_required_failures():
    C = doctor.Check
    assert doctor.exit_code([C("a", "OK", ""), C("b", "WARN", "", required=True), C("c", "FAIL", "")]) == 0
    assert doctor.exit_code([C("a", "OK", ""), C("b", "FAIL", "", required=True)]) == 1
    line = C("camera", "FAIL", "no camera", "plug it in", required=True).line()
    assert line == "FAIL camera      no camera | fix: plug it in"

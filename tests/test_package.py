"""The package as a user installs it: `pip install .` into a fresh virtual environment outside the
repository, then serve, bench and doctor from another directory, with the embedded models found inside the
installed package (not in a checkout), and no top-level `models` or `export` to clash with anyone's."""

import os
import subprocess
import sysconfig
import venv
from pathlib import Path

import pytest

pytest.importorskip("zenoh")

from zenoh_peer import Controller, free_port  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """A fresh venv with s2p2-edge installed from this checkout by pip (a real wheel build). Its
    dependencies come from the test's own environment through a .pth line (no network here)."""
    root = tmp_path_factory.mktemp("fresh")
    env_dir = root / "venv"
    venv.EnvBuilder(with_pip=False).create(env_dir)
    py = env_dir / "bin" / "python"
    site = Path(
        subprocess.check_output(
            [py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], text=True
        ).strip()
    )
    (site / "deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")  # numpy, onnxruntime, zenoh, pip...
    run = subprocess.run(
        [py, "-m", "pip", "install", "--no-deps", "--no-build-isolation", "--no-index", "-q", str(REPO)],
        cwd=root,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert run.returncode == 0, run.stderr[-3000:]
    away = root / "elsewhere"
    away.mkdir()
    return env_dir, away, site


def _run(env_dir, cwd, *args, timeout=300):
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["PATH"] = f"{env_dir / 'bin'}:{env.get('PATH', '/usr/bin:/bin')}"
    return subprocess.run(
        [str(env_dir / "bin" / "s2p2-edge"), *args], cwd=cwd, capture_output=True, text=True, timeout=timeout, env=env
    )


def test_the_wheel_holds_two_names_and_the_embedded_models(installed):
    env_dir, away, site = installed
    top = {p.name for p in site.iterdir()}
    assert {"s2p2_edge", "s2p2_edge_train"} <= top and not {"models", "export"} & top
    assert sorted(p.name for p in (site / "s2p2_edge" / "weights").glob("*.onnx")) == [
        "e3rs_small.onnx",
        "i3rs_small.onnx",
        "segnet_small.onnx",
    ]
    assert sorted(p.name for p in (site / "s2p2_edge_train" / "checkpoints").glob("*.pt")) == [
        "e3rs_small.pt",
        "i3rs_small.pt",
        "segnet_small.pt",
    ]
    where = subprocess.run(
        [
            str(env_dir / "bin" / "python"),
            "-c",
            "import s2p2_edge, s2p2_edge.weights as w; print(s2p2_edge.__file__); "
            "print(w.embedded_path(w.DEFAULT_MODEL))",
        ],
        cwd=away,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert where.returncode == 0, where.stderr
    package, model = where.stdout.split()
    assert package.startswith(str(site)) and model.startswith(str(site)) and str(REPO) not in where.stdout


def test_bench_serve_and_doctor_work_from_any_directory(installed):
    env_dir, away, _ = installed
    bench = _run(env_dir, away, "bench", "--frames", "4", "--warmup", "1")
    assert bench.returncode == 0, bench.stderr[-2000:]
    assert "i3rs_small.onnx" in bench.stdout + bench.stderr
    port = free_port()
    controller = Controller(port, robot="installed")
    try:
        serve = _run(
            env_dir,
            away,
            "serve",
            "--frames",
            "3",
            "--goal",
            "3,0,0",
            "--connect",
            f"tcp/127.0.0.1:{port}",
            "--robot",
            "installed",
        )
        assert serve.returncode == 0, serve.stderr[-2000:]
        assert controller.wait_for(lambda: len(controller.paths) >= 3, 20)
        models = {m.model for _, m in controller.paths}
        assert models and all(m.startswith("i3rs:") for m in models), models
    finally:
        controller.close()
    doctor = _run(env_dir, away, "doctor", "--no-camera", "--only", "onnxruntime,model")
    assert doctor.returncode == 0, doctor.stdout[-2000:] + doctor.stderr[-2000:]
    assert "i3rs_small.onnx" in doctor.stdout


def test_the_embedded_models_answer_to_their_names(installed):
    env_dir, away, _ = installed
    for name in ("i3rs", "e3rs"):
        r = _run(env_dir, away, "bench", "--model", name, "--frames", "2", "--warmup", "0")
        assert r.returncode == 0 and f"{name}_small.onnx" in r.stdout + r.stderr, r.stderr[-2000:]
    missing = _run(env_dir, away, "bench", "--model", "i3rs_tiny", "--frames", "2")
    assert missing.returncode == 2 and "does not exist" in missing.stderr and "Traceback" not in missing.stderr

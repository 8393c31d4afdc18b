"""The documentation cannot rot: every command in README.md and docs/*.md is parsed, checked or run.

* Every line of a ```sh block is a command (``\\`` continuations joined, comments and blank lines
  skipped). ``s2p2-edge ...`` (or ``python -m s2p2_edge ...``) must parse with the real parser; every
  path in a command that names a file of this repository (s2p2_edge/weights/..., deploy/..., benchmarks/...) must
  exist; any other program must be in :data:`OTHER_PROGRAMS`, which names the test or CI step that
  exercises it, and those references are checked to exist too.
* A documented sequence of cheap commands (record -> ppg -> eval-ppg -> eval; bench; sim; doctor) runs
  for real, exactly as written except that output paths go to a temporary folder.
* The controller example in docs/messages.md runs against a real serve on loopback.
* Inline mentions like `s2p2-edge serve --deadline` name real subcommands and options.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import io
import json
import os
import re
import shlex
import signal
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

from s2p2_edge.cli import build_parser

REPO = Path(__file__).resolve().parents[1]
DOCS = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
EXPECTED_DOCS = {"architecture.md", "messages.md", "training.md", "jetson.md", "latency.md", "results.md"}
#: Path prefixes that name files committed in this repository.
REPO_PREFIXES = ("deploy/", "benchmarks/", "tests/", "docs/", "s2p2_edge/", "s2p2_edge_train/", ".ci/")
SHELL_OPERATORS = {"&&", "||", "|", ";", "&", ">", ">>", "<"}


# --------------------------------------------------------------------------- extraction


@dataclass(frozen=True)
class Command:
    doc: str  # path relative to the repository
    line: int  # line of the command's first line in the doc
    text: str  # the command with continuations joined

    @property
    def where(self) -> str:
        return f"{self.doc}:{self.line}"

    @property
    def tokens(self) -> list[str]:
        tokens = shlex.split(self.text, comments=True)
        while tokens and re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*=.*", tokens[0]):  # VAR=value prefixes
            tokens.pop(0)
        return tokens


def fenced_blocks(text: str) -> list[tuple[str, int, list[str]]]:
    """(language, first line number, lines) of every fenced block."""
    blocks, lang, start, lines = [], None, 0, []
    for n, line in enumerate(text.splitlines(), 1):
        fence = re.match(r"^\s*```(\S*)\s*$", line)
        if fence and lang is None:
            lang, start, lines = fence.group(1), n + 1, []
        elif fence and lang is not None and not fence.group(1):
            blocks.append((lang, start, lines))
            lang = None
        elif lang is not None:
            lines.append(line)
    assert lang is None, f"an unclosed ``` block starting at line {start - 1}"
    return blocks


def commands_in(path: Path) -> list[Command]:
    doc = str(path.relative_to(REPO))
    out = []
    for lang, start, lines in fenced_blocks(path.read_text()):
        if lang != "sh":
            continue
        pending, first = "", 0
        for k, line in enumerate(lines):
            stripped = line.strip()
            if not pending and (not stripped or stripped.startswith("#")):
                continue
            if not pending:
                first = start + k
            if stripped.endswith("\\"):
                pending += stripped[:-1] + " "
                continue
            out.append(Command(doc, first, (pending + stripped).strip()))
            pending = ""
        assert not pending, f"{doc}:{first}: a command ends with a continuation"
    return out


ALL_COMMANDS = [c for d in DOCS for c in commands_in(d)]


def prose(text: str) -> str:
    """The text outside fenced blocks."""
    return re.sub(r"^\s*```.*?^\s*```[ \t]*$", "", text, flags=re.S | re.M)


# --------------------------------------------------------------------------- other programs


@dataclass(frozen=True)
class Exercised:
    how: str  # how the references exercise the command
    refs: tuple[str, ...]  # tests/FILE.py::TEST, tests/FILE.py or .ci/run
    wraps_cli: bool = False  # the command runs `-m s2p2_edge ...`, which is parsed as well


DEPLOY_TESTS = "tests/test_deploy.py"
OTHER_PROGRAMS: dict[str, Exercised] = {
    "make run": Exercised(
        "its recipe's s2p2-edge commands parse (make -n run); serve and a controller run in "
        "test_controller_example_against_serve",
        ("tests/test_docs.py::test_make_run_recipe_parses",),
    ),
    "make test": Exercised("CI's entry point", (".ci/run",)),
    "make test-long": Exercised("runs the tests marked long (pytest -m long)", ("tests/test_long_run.py",)),
    "deploy/install-jetson.sh --dry-run": Exercised(
        "run with --dry-run here", (f"{DEPLOY_TESTS}::test_install_dry_run_prints_the_whole_plan_here",)
    ),
    "sudo deploy/install-jetson.sh": Exercised(
        "its plan for JetPack 6 release files, with --build-librealsense --start, as --dry-run; its refusal off a "
        "Jetson; the real install needs a board",
        (
            f"{DEPLOY_TESTS}::test_install_dry_run_follows_the_board_release",
            f"{DEPLOY_TESTS}::test_install_refuses_on_a_non_jetson_without_dry_run",
        ),
    ),
    "deploy/docker/select-base.sh": Exercised(
        "run on L4T release files",
        (f"{DEPLOY_TESTS}::test_select_base_image", f"{DEPLOY_TESTS}::test_select_base_ort_index_and_build_args"),
    ),
    "docker build -f deploy/docker/Dockerfile": Exercised(
        "the Dockerfile is linted and checked; the build itself needs a Jetson (aarch64, L4T base image)",
        (
            f"{DEPLOY_TESTS}::test_dockerfile_lint",
            f"{DEPLOY_TESTS}::test_hadolint_if_installed",
            f"{DEPLOY_TESTS}::test_dockerfile_contents",
        ),
    ),
    "deploy/docker/run.sh": Exercised(
        "run with --dry-run on a fake sysfs",
        (
            f"{DEPLOY_TESTS}::test_run_sh_passes_exactly_the_realsense_devices",
            f"{DEPLOY_TESTS}::test_run_sh_hotplug_and_no_camera",
        ),
    ),
    "deploy/zenoh/make-certs.sh": Exercised(
        "run; the certificates then carry the TLS tests",
        (
            "tests/test_zenoh_security.py::test_make_certs_writes_a_verifiable_set",
            f"{DEPLOY_TESTS}::test_make_certs_refuses_to_overwrite",
        ),
    ),
    "zenohd -c /etc/s2p2-edge/zenoh/router-tls.json5": Exercised(
        "the same router-tls.json5 runs as a router in-process (zenohd itself is not installed here)",
        (
            "tests/test_zenoh_security.py::test_planner_and_controller_talk_through_the_tls_router",
            "tests/test_zenoh_security.py::test_acl_the_controller_certificate_cannot_publish_paths",
        ),
    ),
    "sudo systemctl start s2p2-edge": Exercised(
        "the unit is verified with systemd-analyze; starting it needs the board",
        (f"{DEPLOY_TESTS}::test_systemd_verify_is_clean", f"{DEPLOY_TESTS}::test_systemd_unit_settings"),
    ),
    "journalctl -u s2p2-edge": Exercised(
        "the unit logs to the journal under this name (checked in the unit); reading it needs the board",
        (f"{DEPLOY_TESTS}::test_systemd_unit_settings",),
    ),
    "ros2 run rmw_zenoh_cpp rmw_zenohd": Exercised(
        "the router's file (deploy/zenoh/ros2-router.json5) runs as a router in-process with serve --ros2 and "
        "intruders (ROS 2 is not installed here)",
        (
            "tests/test_zenoh_security.py::test_the_ros2_router_keeps_the_steering_to_the_controller",
            "tests/test_zenoh_security.py::test_serve_ros2_plans_on_the_controllers_goals_through_rmw_zenohd",
        ),
    ),
    "export": Exercised("sets the environment of the ros2 commands that follow it", ("tests/test_ros2.py",)),
    "ros2 node list": Exercised(
        "the node token serve declares is checked byte for byte and seen by a graph subscriber",
        ("tests/test_ros2.py::test_serve_speaks_rmw_zenoh_end_to_end",),
    ),
    "ros2 topic echo": Exercised(
        "what it reads (the path and diagnostics keys, CDR, the attachment) is read by an rmw_zenoh-like "
        "subscriber and by rosbags",
        (
            "tests/test_ros2.py::test_serve_speaks_rmw_zenoh_end_to_end",
            "tests/test_ros2.py::test_ros_path_and_diagnostics_read_back",
        ),
    ),
    "rviz2": Exercised(
        "its 2D Goal Pose (CDR PoseStamped with the attachment, no encoding, on /goal_pose) steers serve",
        ("tests/test_ros2.py::test_serve_speaks_rmw_zenoh_end_to_end",),
    ),
    "ssh -L": Exercised(
        "forwards the Foxglove server's loopback port; the server itself is tested on loopback",
        ("tests/test_live_view.py::test_the_foxglove_server_streams_to_a_client_on_loopback",),
    ),
    "sudo nvpmodel": Exercised(
        "a Jetson tool; doctor's reading of the power mode is tested on a fake board",
        ("tests/test_doctor.py::test_jetson_check_on_a_fake_board",),
    ),
    "sudo jetson_clocks": Exercised(
        "a Jetson tool; doctor's reading of the clocks is tested on a fake board",
        ("tests/test_doctor.py::test_jetson_check_on_a_fake_board",),
    ),
    "torchrun": Exercised(
        "two CPU ranks train under torch.distributed.run -m s2p2_edge train",
        ("tests/test_training.py::test_distributed_data_parallel_under_torchrun",),
        wraps_cli=True,
    ),
    "python controller.py": Exercised(
        "docs/messages.md's controller block runs against serve",
        ("tests/test_docs.py::test_controller_example_against_serve",),
    ),
    "python benchmarks/pipeline_overhead.py": Exercised(
        "its arguments parse with the script's own parser (a run exports full-size models: minutes)",
        ("tests/test_docs.py::test_benchmark_commands_parse",),
    ),
    "python benchmarks/seg_domain_shift.py": Exercised(
        "its arguments parse (a run trains two networks: about 10 minutes); the network's own training, export "
        "and fine-tuning from a release with depth labels run in test_segnet",
        (
            "tests/test_docs.py::test_benchmark_commands_parse",
            "tests/test_segnet.py::test_fine_tuning_from_the_release_on_depth_labels",
        ),
    ),
    "python benchmarks/realism.py": Exercised(
        "its arguments parse; the same statistics and bounds run in test_realism (on the real frames when present)",
        (
            "tests/test_docs.py::test_benchmark_commands_parse",
            "tests/test_realism.py::test_synthetic_statistics_match_the_real_d415_frames",
        ),
    ),
}


def program_entry(tokens: list[str]) -> tuple[str, Exercised] | None:
    """The longest OTHER_PROGRAMS key that is a token prefix of the command."""
    best = None
    for key, entry in OTHER_PROGRAMS.items():
        k = key.split()
        if tokens[: len(k)] == k and (best is None or len(k) > len(best[0].split())):
            best = (key, entry)
    return best


def check_reference(ref: str, key: str) -> None:
    file, _, name = ref.partition("::")
    path = REPO / file
    assert path.is_file(), f"{key!r} is said to be exercised by {ref}, but {file} does not exist"
    if name:
        assert re.search(rf"^def {re.escape(name)}\(", path.read_text(), re.M), (
            f"{key!r} is said to be exercised by {ref}, but {file} has no test {name}"
        )
    if file == ".ci/run":
        assert key in path.read_text(), f".ci/run does not run {key!r}"


# --------------------------------------------------------------------------- parsing


def parse_cli(argv: list[str], where: str) -> argparse.Namespace:
    """argv with the real s2p2-edge parser (a fresh one: --config changes the parser's defaults)."""
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err):
            return build_parser().parse_args(argv)
    except SystemExit as exit_:
        pytest.fail(
            f"{where}: `s2p2-edge {shlex.join(argv)}` does not parse (exit {exit_.code}): {err.getvalue().strip()}"
        )


def repo_paths(tokens: list[str]) -> list[str]:
    """The tokens (or their values) that name files of this repository."""
    found = []
    for token in tokens:
        value = token
        if value.startswith("$("):
            value = value[2:]
        value = value.rstrip(")")
        if value.startswith("--") and "=" in value:
            value = value.split("=", 1)[1]
        for scheme in ("file:", "dir:", "folder:"):
            if value.startswith(scheme):
                value = value[len(scheme) :]
        if value.startswith(REPO_PREFIXES):
            found.append(value)
    return found


def subcommand_parsers() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


# --------------------------------------------------------------------------- the docs themselves


def test_the_docs_are_there_and_link_to_each_other():
    assert EXPECTED_DOCS <= {p.name for p in DOCS}
    readme = (REPO / "README.md").read_text()
    for name in sorted(EXPECTED_DOCS):
        assert f"(docs/{name})" in readme, f"README.md does not link to docs/{name}"
    for doc in DOCS:
        for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", prose(doc.read_text())):
            if re.match(r"[a-z]+:", target):  # https:, file:, mailto:
                continue
            assert (doc.parent / target).exists(), f"{doc.relative_to(REPO)} links to {target}, which is missing"


def test_readme_stays_short_and_keeps_results_in_docs():
    readme = (REPO / "README.md").read_text()
    assert len(readme.splitlines()) < 160, "README.md is meant to stay short: move detail into docs/"
    assert not re.search(r"^## Results", readme, re.M) and "docs/results.md" in readme
    for command in ("make run", "make test", "make test-long"):
        assert any(c.text == command for c in commands_in(REPO / "README.md")), command
    assert "../shared/data/gmrpd" in readme and "skip" in readme


def test_results_keep_their_two_sections():
    results = (REPO / "docs" / "results.md").read_text()
    assert "## Offline results (Table II layout)" in results
    assert "## Closed-loop results (Table III)" in results
    assert "Filled in by `s2p2-edge eval-paper`; see below." in results


def test_there_are_commands_in_every_doc():
    by_doc = {c.doc for c in ALL_COMMANDS}
    for name in (
        "README.md",
        "docs/architecture.md",
        "docs/messages.md",
        "docs/training.md",
        "docs/jetson.md",
        "docs/latency.md",
        "docs/results.md",
    ):
        assert name in by_doc, f"{name} has no ```sh commands"


@pytest.mark.parametrize("command", ALL_COMMANDS, ids=lambda c: c.where)
def test_every_documented_command_is_parsed_or_exercised(command, monkeypatch):
    monkeypatch.chdir(REPO)  # relative paths such as --config deploy/config/serve.toml
    tokens = command.tokens
    assert tokens, f"{command.where}: an empty command"
    assert not tokens[0].startswith((".venv/", "./.venv/")), (
        f"{command.where}: write `s2p2-edge ...` in the docs, not {tokens[0]}"
    )
    operators = SHELL_OPERATORS.intersection(tokens)
    assert not operators, f"{command.where}: one command per line, without {' '.join(sorted(operators))}"
    missing = [path for path in repo_paths(tokens) if not (REPO / path).exists()]
    if missing:
        pytest.fail(f"{command.where}: {', '.join(missing)} not in the repository")
    if tokens[0] == "s2p2-edge":
        parse_cli(tokens[1:], command.where)
        return
    if tokens[:3] == ["python", "-m", "s2p2_edge"]:
        parse_cli(tokens[3:], command.where)
        return
    entry = program_entry(tokens)
    if entry is None:
        pytest.fail(
            f"{command.where}: `{command.text}` is neither s2p2-edge nor in OTHER_PROGRAMS of "
            f"tests/test_docs.py; add it there with the test or CI step that runs it"
        )
    key, exercised = entry
    for ref in exercised.refs:
        check_reference(ref, key)
    if exercised.wraps_cli:
        at = next((i for i in range(len(tokens) - 1) if tokens[i : i + 2] == ["-m", "s2p2_edge"]), None)
        assert at is not None, f"{command.where}: {key} should run `-m s2p2_edge ...`"
        parse_cli(tokens[at + 2 :], command.where)


def test_every_other_program_is_still_documented_and_referenced():
    """No stale entries: each key is used by some documented command, and its references exist."""
    used = {
        program_entry(c.tokens)[0]
        for c in ALL_COMMANDS
        if c.tokens[0] != "s2p2-edge" and c.tokens[:3] != ["python", "-m", "s2p2_edge"] and program_entry(c.tokens)
    }
    assert set(OTHER_PROGRAMS) == used, f"entries no doc uses: {sorted(set(OTHER_PROGRAMS) - used)}"
    for key, exercised in OTHER_PROGRAMS.items():
        for ref in exercised.refs:
            check_reference(ref, key)


def test_inline_mentions_name_real_subcommands_and_options():
    parsers = subcommand_parsers()
    for doc in DOCS:
        for span in re.findall(r"`([^`\n]+)`", prose(doc.read_text())):
            words = span.split()
            if len(words) < 2 or words[0] != "s2p2-edge" or words[1].startswith("-") or words[1].isupper():
                continue
            if words[1] not in parsers:
                pytest.fail(f"{doc.relative_to(REPO)}: `{span}` names no subcommand")
            options = parsers[words[1]]._option_string_actions
            for word in words[2:]:
                flag = word.split("=", 1)[0]
                if flag.startswith("--") and flag not in options:
                    pytest.fail(f"{doc.relative_to(REPO)}: `{span}`: {words[1]} has no option {flag}")


# --------------------------------------------------------------------------- commands that run


#: Commands run end to end, in this order, exactly as documented except that the outputs they write
#: (and read back) go to a temporary folder: (doc, command, what its output must contain).
RUN_SEQUENCE = [
    ("README.md", "s2p2-edge info --camera synthetic --json", '"width"'),
    ("docs/training.md", "s2p2-edge record --camera synthetic:1 --frames 10 --out run.db3", ""),
    ("docs/training.md", "s2p2-edge info --camera file:run.db3", ""),
    ("docs/architecture.md", "s2p2-edge info --camera file:run.db3 --json", '"frames"'),
    (
        "docs/training.md",
        "s2p2-edge ppg --camera file:run.db3 --segmentation depth --frames 4 "
        "--goals-per-frame 2 --input-size 128x192 --out ds/",
        "",
    ),
    ("docs/training.md", "s2p2-edge record --camera synthetic:1 --frames 10 --out rec/", ""),
    (
        "docs/training.md",
        "s2p2-edge ppg --camera dir:rec/ --segmentation depth --frames 4 --goals-per-frame 2 "
        "--input-size 128x192 --out ds_labelled/",
        "",
    ),
    ("docs/training.md", "s2p2-edge eval-ppg --dataset ds_labelled/ --split all", "SR"),
    ("docs/architecture.md", "s2p2-edge eval-seg --camera dir:rec/ --frames 2", "segmentation 'depth'"),
    ("docs/training.md", "s2p2-edge eval --model i3rs --dataset ds_labelled/ --split all", "SR"),
    ("docs/training.md", "s2p2-edge bench --model i3rs --camera synthetic --frames 20 --warmup 2", "end-to-end"),
    ("docs/architecture.md", "s2p2-edge sim --planner astar --episodes 1", "SR"),
    ("docs/jetson.md", "s2p2-edge doctor --no-camera", "all required checks passed"),
    ("docs/jetson.md", "s2p2-edge doctor --only onnxruntime,gpu,trt-cache,model --json", '"checks"'),
]
#: What the sequence writes, relative to where a reader runs it; rewritten into tmp_path.
OUTPUTS = ("run.db3", "rec/", "ds/", "ds_labelled/")
#: Files each output must hold afterwards.
PRODUCTS = {"run.db3": "", "rec/": "camera.json", "ds/": "manifest.json", "ds_labelled/": "manifest.json"}


def rewrite_outputs(tokens: list[str], tmp: Path) -> list[str]:
    out = []
    for token in tokens:
        scheme = next((s for s in ("file:", "dir:") if token.startswith(s)), "")
        value = token[len(scheme) :]
        if value in OUTPUTS:
            token = scheme + str(tmp / value) + ("/" if value.endswith("/") else "")
        out.append(token)
    return out


def run_cli(argv: list[str], timeout: float = 120, **kw) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run(
        [sys.executable, "-m", "s2p2_edge", *argv],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=REPO,
        env=env,
        **kw,
    )


def test_the_documented_sequence_runs(tmp_path):
    documented = {(c.doc, c.text) for c in ALL_COMMANDS}
    for doc, text, _ in RUN_SEQUENCE:
        assert (doc, text) in documented, f"`{text}` is no longer in {doc}: update RUN_SEQUENCE with the doc"
    for doc, text, expect in RUN_SEQUENCE:
        argv = rewrite_outputs(shlex.split(text)[1:], tmp_path)
        result = run_cli(argv)
        assert result.returncode == 0, f"{doc}: `{text}` exited {result.returncode}:\n{result.stderr[-2000:]}"
        assert expect in result.stdout, f"{doc}: `{text}` printed no {expect!r}:\n{result.stdout[-2000:]}"
        if getattr(parse_cli(argv, doc), "json", None) is True:  # --json as a flag: stdout is one JSON value
            json.loads(result.stdout)
    for name, inside in PRODUCTS.items():
        assert (tmp_path / name / inside).exists(), f"the sequence did not write {name}{inside}"


def controller_block() -> str:
    blocks = [
        lines
        for lang, _, lines in fenced_blocks((REPO / "docs" / "messages.md").read_text())
        if lang == "python" and any("zenoh.open" in line for line in lines)
    ]
    assert len(blocks) == 1, "docs/messages.md should hold one Python controller example"
    return "\n".join(blocks[0]) + "\n"


def free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_controller_example_against_serve(tmp_path):
    """The documented pair: `s2p2-edge serve --camera synthetic --realtime --listen ...` and
    `python controller.py ENDPOINT`, on a free loopback port instead of 7447."""
    documented = {c.text for c in commands_in(REPO / "docs" / "messages.md")}
    assert "s2p2-edge serve --camera synthetic --realtime --listen tcp/127.0.0.1:7447" in documented
    assert "python controller.py tcp/127.0.0.1:7447" in documented
    script = tmp_path / "controller.py"
    script.write_text(controller_block())
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    log = tmp_path / "serve.log"
    with open(log, "w") as log_file:  # a file, not a pipe: serve must never block on its own output
        serve = subprocess.Popen(
            [sys.executable, "-m", "s2p2_edge", "serve", "--camera", "synthetic", "--realtime", "--listen", endpoint],
            cwd=REPO,
            env=env,
            stdout=log_file,
            stderr=subprocess.STDOUT,
        )
        try:
            controller = subprocess.run(
                [sys.executable, str(script), endpoint, "12"],  # seconds: room for a loaded machine
                capture_output=True,
                text=True,
                timeout=60,
                cwd=tmp_path,
                env=env,
            )
        finally:
            serve.send_signal(signal.SIGTERM)
            try:
                serve.wait(timeout=20)
            except subprocess.TimeoutExpired:
                serve.kill()
                serve.wait()
    serve_err = log.read_text()
    assert controller.returncode == 0, controller.stderr[-2000:]
    summary = [line for line in controller.stdout.splitlines() if line.startswith("summary ")]
    assert summary, f"no summary line:\n{controller.stdout[-2000:]}\nserve:\n{serve_err[-2000:]}"
    seen = json.loads(summary[-1][len("summary ") :])
    assert seen["alive"] is True and seen["status"] >= 2, seen
    assert seen["valid_paths"] > 10, f"{seen}\nserve:\n{serve_err[-2000:]}"
    assert "MOVE along 25 points" in controller.stdout
    assert serve.returncode == 0, serve_err[-2000:]


def test_make_run_recipe_parses():
    """`make run`'s s2p2-edge commands (echo and serve), as make would run them, parse with the real parser."""
    try:
        result = subprocess.run(["make", "-n", "run"], capture_output=True, text=True, timeout=30, cwd=REPO)
    except FileNotFoundError:
        pytest.skip("make is not installed")
    assert result.returncode == 0, result.stderr
    script = result.stdout.replace("\\\n", " ")
    found = []
    for segment in re.split(r"[;&|{}\n]+", script):
        words = shlex.split(segment, comments=True)
        if words and words[0].endswith("/bin/s2p2-edge"):
            parse_cli(words[1:], "Makefile (make -n run)")
            found.append(words[1])
    assert found == ["echo", "serve"], found


class _Parsed(Exception):
    pass


BENCHMARK_COMMANDS = [
    c for c in ALL_COMMANDS if c.tokens[0] == "python" and len(c.tokens) > 1 and c.tokens[1].startswith("benchmarks/")
]


@pytest.mark.parametrize("command", BENCHMARK_COMMANDS, ids=lambda c: c.where)
def test_benchmark_commands_parse(command, monkeypatch):
    """A documented `python benchmarks/X.py ...` parses with the script's own argparse parser (without running)."""
    script = REPO / command.tokens[1]
    monkeypatch.syspath_prepend(str(REPO))
    spec = importlib.util.spec_from_file_location(f"_docs_{script.stem}", script)
    module = importlib.util.module_from_spec(spec)
    try:
        spec.loader.exec_module(module)
    except ImportError as err:
        pytest.skip(f"{script.name} needs {err.name}")
    original = argparse.ArgumentParser.parse_args

    def parse_then_stop(self, args=None, namespace=None):
        original(self, args, namespace)
        raise _Parsed

    monkeypatch.setattr(argparse.ArgumentParser, "parse_args", parse_then_stop)
    monkeypatch.setattr(sys, "argv", [str(script), *command.tokens[2:]])
    err = io.StringIO()
    with pytest.raises(_Parsed), contextlib.redirect_stderr(err):
        try:
            module.main()
        except SystemExit as exit_:
            pytest.fail(
                f"{command.where}: `{command.text}` does not parse (exit {exit_.code}): {err.getvalue().strip()}"
            )

"""The program's log lines: one per record on stderr, the level from --log-level or $S2P2_LOG_LEVEL, and
under systemd (stderr is the journal's stream) the syslog priority prefix journald files them by."""

import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

SNIPPET = (
    "import logging; from s2p2_edge.logs import configure; configure(); log = logging.getLogger('s2p2_edge.x');"
    " log.debug('quiet'); log.info('planning'); log.warning('late frame'); log.error('bad\\nsecond line')"
)


def _run(tmp_path, env_extra, *argv, journal=False):
    err = tmp_path / "stderr.txt"
    with open(err, "w") as fh:
        env = {k: v for k, v in os.environ.items() if k not in ("JOURNAL_STREAM", "S2P2_LOG_LEVEL")}
        env.update(env_extra)
        if journal:
            st = os.fstat(fh.fileno())
            env["JOURNAL_STREAM"] = f"{st.st_dev}:{st.st_ino}"
        code = subprocess.run(
            [sys.executable, *argv], cwd=REPO, stdout=subprocess.DEVNULL, stderr=fh, env=env, timeout=120
        ).returncode
    return code, err.read_text()


def test_under_systemd_each_line_carries_its_priority(tmp_path):
    code, err = _run(tmp_path, {"S2P2_LOG_LEVEL": "info"}, "-c", SNIPPET, journal=True)
    assert code == 0
    assert err.splitlines() == [
        "<6>s2p2_edge.x: planning",
        "<4>s2p2_edge.x: late frame",
        "<3>s2p2_edge.x: bad",
        "<3>second line",
    ]


def test_on_a_terminal_the_level_is_named_and_warnings_are_the_default(tmp_path):
    code, err = _run(tmp_path, {}, "-c", SNIPPET)
    assert code == 0
    assert err.splitlines() == ["WARNING s2p2_edge.x: late frame", "ERROR s2p2_edge.x: bad", "second line"]
    # another stream than the journal's (a redirect inside the unit) gets the terminal's format
    code, err = _run(tmp_path, {"JOURNAL_STREAM": "1:2"}, "-c", SNIPPET)
    assert err.startswith("WARNING s2p2_edge.x: late frame")


def test_the_program_takes_its_level_from_the_command_line_or_the_environment(tmp_path):
    code, err = _run(tmp_path, {"S2P2_LOG_LEVEL": "chatty"}, "-m", "s2p2_edge", "info", "--camera", "synthetic")
    assert code == 0 and "S2P2_LOG_LEVEL" in err and "chatty" in err and "Traceback" not in err
    code, err = _run(tmp_path, {}, "-m", "s2p2_edge", "--log-level", "loud", "info", "--camera", "synthetic")
    assert code == 2 and "unknown log level 'loud'" in err and err.count("\n") == 1
    code, err = _run(tmp_path, {}, "-m", "s2p2_edge", "--log-level", "error", "info", "--camera", "nosuch")
    assert code == 2 and err.startswith("s2p2-edge info: error: unknown camera")  # the command's name, not 'error'

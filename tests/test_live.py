"""Watching a run live: --connect, --spawn and --serve stream the run to a viewer while the .rrd is written.

Headless: the "viewer" is rerun's own gRPC server started by the test on
127.0.0.1, saving what it receives to a file (`rerun --save`), which then
reads back to the same run as the log ciddp wrote.
"""

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from ciddp.controller.log import read_run
from ciddp.controller.scenario import REPO_ROOT
from samples import default_sigint

def rerun_executable() -> Path:
    """The rerun binary that ships with rerun-sdk (not its Python launcher, so signals reach it)."""
    try:
        import rerun_cli
    except ImportError:
        return Path("/nonexistent/rerun")
    return Path(rerun_cli.__file__).parent / "rerun"


RERUN = rerun_executable()
RUN = ["run", "hop_in_place", "--plant", "model", "--duration", "0.3"]

pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(not RERUN.exists(), reason="the rerun executable is not installed")]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def url(port: int) -> str:
    return f"rerun+http://127.0.0.1:{port}/proxy"


def wait_for_port(port: int, process=None, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert process is None or process.poll() is None, "the server died"
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
            return
        except OSError:
            time.sleep(0.1)
    pytest.fail(f"nothing listens on 127.0.0.1:{port}")


def stop(pid: int) -> None:
    """SIGINT a rerun server (it then finishes its file) and wait for it to go. The server must be
    started with SIGINT at its default (samples.default_sigint), or this waits its 30 s for nothing."""
    try:
        os.kill(pid, signal.SIGINT)
    except ProcessLookupError:
        return
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return
        try:
            if os.waitpid(pid, os.WNOHANG)[0] == pid:
                return
        except ChildProcessError:
            pass
        time.sleep(0.1)
    os.kill(pid, signal.SIGKILL)


def ciddp(*args, env=None):
    # SIGINT at its default: a viewer it spawns inherits that, and stop() ends it.
    return subprocess.run([sys.executable, "-m", "ciddp.controller.cli", *args], capture_output=True, text=True,
                          cwd=REPO_ROOT, timeout=300, env=env, preexec_fn=default_sigint)


def assert_same_run(received: Path, logged: Path) -> None:
    """The viewer got the whole run: the same trace, bit for bit, as the .rrd file."""
    got, want = read_run(received), read_run(logged)
    assert want.complete and got.complete and got.summary == want.summary
    assert got.trace.n_plant == want.trace.n_plant == 300
    for field in ("x", "u", "X_plan", "solve_ms"):
        assert getattr(got.trace, field).tobytes() == getattr(want.trace, field).tobytes(), field


def test_connect_streams_to_a_running_viewer_and_still_writes_the_log(tmp_path):
    port, received, log = free_port(), tmp_path / "received.rrd", tmp_path / "run.rrd"
    server = subprocess.Popen([str(RERUN), "--bind", "127.0.0.1", "--port", str(port), "--save", str(received)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, preexec_fn=default_sigint)
    try:
        wait_for_port(port, server)
        result = ciddp(*RUN, "--connect", "--url", url(port), "--out", str(log))
        assert result.returncode == 0, result.stderr
    finally:
        stop(server.pid)
    assert_same_run(received, log)


def test_spawn_starts_the_viewer_and_streams_to_it(tmp_path):
    """--spawn starts `rerun` from PATH: here a stand-in that is rerun's headless server saving to a file."""
    port, received, log = free_port(), tmp_path / "received.rrd", tmp_path / "run.rrd"
    bin_dir, pid_file = tmp_path / "bin", tmp_path / "viewer.pid"
    bin_dir.mkdir()
    stand_in = bin_dir / "rerun"
    # Its output to a file: a detached viewer keeps whatever it inherits open after ciddp exits.
    stand_in.write_text(f'#!/bin/sh\necho $$ > "{pid_file}"\n'
                        f'exec "{RERUN}" --bind 127.0.0.1 --save "{received}" "$@" > "{tmp_path}/viewer.out" 2>&1\n')
    stand_in.chmod(0o755)
    # A display to open it on, as a desktop has (the stand-in needs none).
    env = dict(os.environ, PATH=f"{bin_dir}{os.pathsep}{os.environ['PATH']}", DISPLAY=":0")
    try:
        result = ciddp(*RUN, "--spawn", "--url", url(port), "--out", str(log), env=env)
        assert result.returncode == 0, result.stderr
        assert pid_file.exists(), "the viewer was not spawned"
    finally:
        if pid_file.exists():
            stop(int(pid_file.read_text()))
    assert_same_run(received, log)


def test_serve_hosts_the_run_for_a_viewer_that_connects_later(tmp_path, monkeypatch, capsys):
    """--serve: a gRPC server in the ciddp process (bound to --url's host) and a web viewer pointed at it;
    a viewer connecting after the run still gets all of it."""
    import rerun as rr

    from ciddp.controller import cli
    port, web_port, received, log = free_port(), free_port(), tmp_path / "received.rrd", tmp_path / "run.rrd"
    web_viewer = {}
    monkeypatch.setattr(rr, "serve_web_viewer", lambda **kwargs: web_viewer.update(kwargs))

    def a_viewer_connects_then_ctrl_c(live):
        served_url = live.url
        assert served_url == url(port)
        viewer = subprocess.Popen([str(RERUN), "--connect", served_url, "--save", str(received),
                                   "--bind", "127.0.0.1", "--port", str(free_port())],
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, preexec_fn=default_sigint)
        deadline = time.monotonic() + 60
        try:
            while time.monotonic() < deadline:
                try:
                    if read_run(received).summary is not None:
                        return
                except Exception:  # not there yet, or still being written
                    pass
                time.sleep(0.3)
            pytest.fail("the viewer did not receive the run")
        finally:
            stop(viewer.pid)
    monkeypatch.setattr(cli, "_serve_until_interrupted", a_viewer_connects_then_ctrl_c)
    assert cli.main([*RUN, "--serve", "--url", url(port), "--web-port", str(web_port), "--out", str(log)]) == 0
    assert web_viewer == {"bind_ip": "127.0.0.1", "web_port": web_port, "open_browser": True,
                          "connect_to": url(port)}
    # The page that opens the run, not rerun's welcome page: its url query names our server.
    link = f"http://127.0.0.1:{web_port}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{port}%2Fproxy"
    assert f"watch the run in a browser: {link}\n" in capsys.readouterr().err
    assert_same_run(received, log)


def test_a_viewer_that_goes_away_does_not_stop_the_run(tmp_path):
    port, received, log = free_port(), tmp_path / "received.rrd", tmp_path / "run.rrd"
    server = subprocess.Popen([str(RERUN), "--bind", "127.0.0.1", "--port", str(port), "--save", str(received)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, preexec_fn=default_sigint)
    wait_for_port(port, server)
    proc = subprocess.Popen([sys.executable, "-m", "ciddp.controller.cli", "run", "hop_in_place", "--plant", "model",
                             "--duration", "3", "--connect", "--url", url(port), "--out", str(log)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO_ROOT)
    try:
        deadline = time.monotonic() + 120
        while not (log.exists() and log.stat().st_size > 100_000):  # the run is under way
            assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
            time.sleep(0.05)
    finally:
        stop(server.pid)
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err
    run = read_run(log)
    assert run.complete and run.trace.n_plant == 3000


def test_a_listener_that_never_reads_is_given_up_and_the_log_is_whole(tmp_path):
    """A --connect target that accepts and then reads nothing (a hung viewer, or not a viewer at
    all): the run goes on without it, the command ends, and the log holds the whole run."""

    listener = socket.socket()
    listener.bind(("127.0.0.1", 0))
    listener.listen()
    accepted = []

    def accept_and_never_read():
        while True:
            try:
                accepted.append(listener.accept()[0])
            except OSError:  # closed at the end of the test
                return
    threading.Thread(target=accept_and_never_read, daemon=True).start()
    log, summary = tmp_path / "run.rrd", tmp_path / "run.json"
    try:
        began = time.monotonic()
        # 2 s of the model plant: rows enough to fill the socket's buffers, so the flushes wait.
        result = ciddp("run", "hop_in_place", "--plant", "model", "--duration", "2", "--connect",
                       "--url", url(listener.getsockname()[1]), "--out", str(log), "--json", str(summary))
        took = time.monotonic() - began
    finally:
        listener.close()
        for connection in accepted:
            connection.close()
    assert result.returncode == 0, result.stderr
    assert "does not answer" in result.stderr and took < 90, (took, result.stderr)
    run = read_run(log)
    assert run.complete and run.trace.n_plant == 2000
    assert run.summary["hops"] == json.loads(summary.read_text())["hops"]


def test_serve_on_an_address_in_use_is_one_line_before_the_run(tmp_path):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        result = ciddp(*RUN, "--serve", "--url", url(port), "--out", str(tmp_path / "run.rrd"))
    assert result.returncode == 2 and result.stderr.count("\n") == 1, result.stderr
    assert result.stderr.startswith(f"ciddp: error: --serve: cannot listen at {url(port)} (")
    assert not (tmp_path / "run.rrd").exists()


def test_serve_when_the_web_viewers_port_is_taken_is_one_line_before_the_run(tmp_path):
    """The web viewer rerun serves beside the data listens on its own port (--web-port, 9090 by
    default) whatever --url's port: taken, the run ended in a traceback after its start, leaving a
    log of nothing. A free port of the test's, not 9090: other runs on the machine may hold that."""
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        web_port = taken.getsockname()[1]
        result = ciddp(*RUN, "--serve", "--url", url(free_port()), "--web-port", str(web_port),
                       "--out", str(tmp_path / "run.rrd"))
    assert result.returncode == 2 and result.stderr.count("\n") == 1, result.stderr
    assert result.stderr.startswith(f"ciddp: error: --serve: the web viewer's port {web_port} is in use (")
    assert not (tmp_path / "run.rrd").exists()


def test_spawn_without_a_display_is_one_line_before_the_run(tmp_path):
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    result = ciddp(*RUN, "--spawn", "--out", str(tmp_path / "run.rrd"), env=env)
    assert result.returncode == 2 and result.stderr.startswith("ciddp: error: --spawn: no display"), result.stderr
    assert result.stderr.count("\n") == 1 and not (tmp_path / "run.rrd").exists()

"""``bench serve [--port P] [--web-port W]``: a Rerun web viewer + gRPC server on 127.0.0.1.

Runs the ``rerun`` CLI shipped in the rerun-sdk wheel as a subprocess::

    rerun --serve-web --bind 127.0.0.1 --port P --web-viewer-port W

(the SDK's own ``rr.serve_grpc()`` binds 0.0.0.0, the CLI's ``--bind`` does not), prints the
URL that live runs connect to (``bench run --rerun rerun+http://127.0.0.1:P/proxy``) and the
web-viewer address, and runs until Ctrl-C / SIGTERM.

Usage analytics: the viewer CLI keeps its analytics switch in
``$XDG_CONFIG_HOME/rerun/analytics.json`` (``rerun analytics disable`` writes it under the
home folder). ``bench serve`` instead gives the subprocess a private, temporary
``XDG_CONFIG_HOME``/``XDG_DATA_HOME`` holding ``{"analytics_enabled": false}``: no analytics
are sent, no first-run notice is printed and nothing is written to the user's home; the
folder is removed on exit.

The viewer process dies with ``bench serve`` (``bench.procs.die_with_parent``): a SIGKILLed
``bench serve`` leaves no viewer holding its ports (only the private folder under the temp
folder, ``bench-rerun-*``, which nothing reads again).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import shutil
import signal
import socket
import subprocess
import tempfile
import time
from pathlib import Path

from bench.config import ConfigError
from bench.procs import die_with_parent

HOST = "127.0.0.1"


def rerun_cli_path() -> str:
    """The ``rerun`` binary of the installed rerun-sdk wheel (``rerun_cli`` package), else PATH."""
    spec = importlib.util.find_spec("rerun_cli")
    if spec and spec.submodule_search_locations:
        exe = Path(list(spec.submodule_search_locations)[0]) / ("rerun.exe" if os.name == "nt" else "rerun")
        if exe.is_file():
            return str(exe)
    found = shutil.which("rerun")
    if not found:
        raise ConfigError("bench serve: the rerun CLI was not found (install rerun-sdk)")
    return found


def _listening(port: int) -> bool:
    try:
        with socket.create_connection((HOST, port), timeout=0.2):
            return True
    except OSError:
        return False


class Server:
    """The rerun viewer server subprocess; ``url`` is what ``bench run --rerun`` takes."""

    def __init__(self, port: int = 9876, web_port: int = 9090, start_timeout_s: float = 15.0, quiet: bool = True):
        for what, p in (("--port", port), ("--web-port", web_port)):
            if not 1 <= p <= 65535:
                raise ConfigError(f"bench serve {what} {p}: must be 1..65535")
        if port == web_port:
            raise ConfigError("bench serve: --port and --web-port must differ")
        self.port, self.web_port = port, web_port
        self.url = f"rerun+http://{HOST}:{port}/proxy"
        self.web_url = f"http://{HOST}:{web_port}/?url=rerun%2Bhttp%3A%2F%2F{HOST}%3A{port}%2Fproxy"
        for what, p in (("--port", port), ("--web-port", web_port)):
            if _listening(p):
                raise ConfigError(f"bench serve {what} {p}: port {p} on {HOST} is already in use; choose another with "
                                  f"{what}")
        self._tmp = tempfile.mkdtemp(prefix="bench-rerun-")
        cfg = Path(self._tmp, "config", "rerun")
        cfg.mkdir(parents=True)
        data = Path(self._tmp, "data")
        (cfg / "analytics.json").write_text(json.dumps({
            "analytics_enabled": False, "analytics_id": "bench-analytics-disabled", "metadata": {},
            "config_file_path": str(cfg / "analytics.json"), "data_dir_path": str(data / "rerun" / "analytics"),
        }))
        # NO_COLOR: the server's log lines are plain text (no ANSI colour codes in a log file or a pipe)
        env = dict(os.environ, XDG_CONFIG_HOME=str(cfg.parent), XDG_DATA_HOME=str(data), NO_COLOR="1",
                   RUST_LOG_STYLE="never")
        cmd = [rerun_cli_path(), "--serve-web", "--bind", HOST, "--port", str(port),
               "--web-viewer-port", str(web_port), "--hide-welcome-screen"]
        # quiet: the server's log goes to a file in the private folder (read back by stop())
        self._log = open(Path(self._tmp, "server.log"), "w+") if quiet else None
        me = os.getpid()
        # the viewer dies with this process, even a SIGKILLed one, and frees its ports (bench.procs)
        self.proc = subprocess.Popen(cmd, env=env, stdin=subprocess.DEVNULL, stdout=self._log,
                                     stderr=subprocess.STDOUT, preexec_fn=lambda: die_with_parent(signal.SIGKILL, me))
        deadline = time.monotonic() + start_timeout_s
        while not (_listening(port) and _listening(web_port)):
            if self.proc.poll() is not None or time.monotonic() > deadline:
                out = self.stop()
                raise ConfigError(f"bench serve: the rerun server did not start on {HOST}:{port}/{web_port}: {out[-800:]}")
            time.sleep(0.05)

    def wait(self) -> int:
        return self.proc.wait()

    def stop(self, timeout_s: float = 5.0) -> str:
        """Stop the server (SIGTERM, then SIGKILL) and return its output."""
        if self.proc.poll() is None:
            self.proc.terminate()
        try:
            self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        out = ""
        if self._log is not None:
            self._log.seek(0)
            out = self._log.read()
            self._log.close()
            self._log = None
        shutil.rmtree(self._tmp, ignore_errors=True)
        return out


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser("serve", help="run a Rerun web viewer + gRPC server on 127.0.0.1 for live runs",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--port", type=int, default=9876, help="gRPC port live runs connect to (default 9876)")
    p.add_argument("--web-port", type=int, default=9090, help="HTTP port of the web viewer (default 9090)")
    return p


def main(args: argparse.Namespace) -> int:
    server = Server(args.port, args.web_port, quiet=False)
    print(f"Rerun server on {HOST} (pid {server.proc.pid}); live runs: bench run --rerun {server.url}")
    print(f"web viewer: {server.web_url}")
    print("Ctrl-C to stop.", flush=True)
    prev = signal.signal(signal.SIGTERM, lambda *_: (_ for _ in ()).throw(KeyboardInterrupt()))
    try:
        return server.wait()
    except KeyboardInterrupt:
        print("\nstopping the Rerun server", flush=True)
        return 0
    finally:
        server.stop()
        signal.signal(signal.SIGTERM, prev)

"""Start an annotation server: open the session (inputs, labels file, its lock, the detector) and run uvicorn.

``open_session`` validates everything before the model loads; ``AppServer`` runs the app on a background thread
(tests, benchmarks) and ``AppServer.run`` in the foreground (the command line). Only loopback addresses are
served unless ``allow_remote`` (the app can read the image folder and write the labels file).
"""

from __future__ import annotations

import fcntl
import ipaddress
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import IO

from catfree3d.annotate.labels import LabelsWriter
from catfree3d.annotate.load import Inputs, load_entries
from catfree3d.annotate.session import Session
from catfree3d.errors import InputError

#: Seconds a background server may take to start listening.
START_TIMEOUT_S = 30.0


def is_loopback(host: str) -> bool:
    """Whether ``host`` names this machine only (localhost, 127.0.0.0/8, ::1)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def check_host(host: str, allow_remote: bool) -> None:
    """InputError for a non-loopback host without ``allow_remote``."""
    if not is_loopback(host) and not allow_remote:
        raise InputError(f"--host {host}: serves other machines, which could then read the images and write the "
                         "labels; give --allow-remote to do it anyway")


def check_port(host: str, port: int) -> None:
    """InputError when ``host:port`` cannot be listened on (in use, or not an address of this machine)."""
    import socket

    if not 0 <= port <= 65535:
        raise InputError(f"--port: must lie in 0..65535, got {port}")
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as sock:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind((host, port))
        except OSError as exc:
            raise InputError(f"--host {host} --port {port}: cannot listen there ({exc.strerror or exc})") from None


def default_export_path(out: Path) -> Path:
    """``labels.json`` -> ``labels.accepted.json`` beside it."""
    return out.with_name(f"{out.stem}.accepted{out.suffix or '.json'}")


def _lock(out: Path) -> IO[bytes]:
    """An exclusive lock on ``.<out>.lock`` beside the labels file, held while the returned file stays open."""
    out.parent.mkdir(parents=True, exist_ok=True)
    handle = open(out.with_name(f".{out.name}.lock"), "ab")
    try:
        fcntl.flock(handle.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        handle.close()
        raise InputError(f"{out}: another catfree3d annotate is writing this labels file (lock "
                         f".{out.name}.lock); open its page instead") from None
    return handle


@dataclass
class Opened:
    """An opened session: the session, the image root, the export path and the held lock of the labels file."""

    session: Session
    image_root: Path
    export: Path
    lock: IO[bytes]


def open_session(inputs: Inputs, out: Path, *, export: Path | None = None, bundle: Path | None = None,
                 threads: int | None = None, samples: int | None = None, seed: int = 0) -> Opened:
    """Validate the inputs, lock ``out``, read what it holds, load the detector; nothing is written yet."""
    if out.is_dir():
        raise InputError(f"--out: {out} is a folder; give the labels file name (e.g. labels.json)")
    export = default_export_path(out) if export is None else export
    if export.resolve() == out.resolve():
        raise InputError("--export: must differ from --out (the export holds only the accepted objects)")
    lock = _lock(out)
    try:
        from catfree3d.runtime.bundle import default_bundle_path, read_spec

        rule = read_spec(default_bundle_path() if bundle is None else bundle).depth_map_rule
        entries, root, kept = load_entries(inputs, out, rule)
        from catfree3d.annotate.predictor import Predictor

        predictor = Predictor(bundle, threads=threads, samples=samples, seed=seed)
        session = Session(entries, predictor, on_change=LabelsWriter(out, kept))
        if kept["annotations"]:
            session.reserve_ids(max(int(a["id"]) for a in kept["annotations"] if isinstance(a.get("id"), int)))
    except BaseException:
        lock.close()
        raise
    return Opened(session, root, export, lock)


class AppServer:
    """uvicorn serving the app of an opened session on ``host:port`` (port 0: a free one)."""

    def __init__(self, opened: Opened, host: str = "127.0.0.1", port: int = 0) -> None:
        import uvicorn

        from catfree3d.annotate.server import create_app

        hosts = ["127.0.0.1", "localhost", "[::1]"] if is_loopback(host) else ["*"]
        app = create_app(opened.session, opened.image_root, opened.export, hosts)
        config = uvicorn.Config(app, host=host, port=port, log_level="warning", access_log=False)
        self.server = uvicorn.Server(config)
        self.host = host
        self._thread: threading.Thread | None = None

    @property
    def url(self) -> str:
        """The page's address (after start)."""
        sock = self.server.servers[0].sockets[0]
        host, port = sock.getsockname()[:2]
        return f"http://{'127.0.0.1' if host in ('0.0.0.0', '::') else host}:{port}/"

    def run(self, on_ready=None) -> None:  # noqa: ANN001 - a callable(url)
        """Serve in the foreground until interrupted; ``on_ready(url)`` is called once it listens."""
        if on_ready is not None:
            threading.Thread(target=self._announce, args=(on_ready,), daemon=True).start()
        self.server.run()

    def _announce(self, on_ready) -> None:  # noqa: ANN001
        self._wait_started()
        on_ready(self.url)

    def start(self) -> str:
        """Serve on a background thread; returns the URL once it listens."""
        self._thread = threading.Thread(target=self.server.run, daemon=True)
        self._thread.start()
        self._wait_started()
        return self.url

    def _wait_started(self) -> None:
        deadline = time.monotonic() + START_TIMEOUT_S
        while not self.server.started:
            if time.monotonic() > deadline or (self._thread is not None and not self._thread.is_alive()):
                raise RuntimeError("the annotation server did not start")
            time.sleep(0.02)

    def stop(self) -> None:
        """Stop a background server and wait for it (bounded)."""
        self.server.should_exit = True
        if self._thread is not None:
            self._thread.join(timeout=10)


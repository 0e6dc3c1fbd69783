"""A resident process for ``flexcontact run``: ``flexcontact server start``.

A new process spends most of a warm ``flexcontact run`` importing JAX, Equinox and
flexcontact (about 1.7 s of 4 on a 2-core machine) and loading its compiled programs.
``flexcontact server start`` starts a process that has done so and stays; a later
``flexcontact run`` (the console script's ``main``, which imports neither JAX nor Typer)
hands it its arguments, prints what the command prints there and exits with its status.
The server keeps what a process keeps between two ``simulate`` calls (traced programs,
loaded C objects), so that a run of a structure it has seen starts at once.

- **Found only by a client in the same environment.** The socket's name is a hash of
  flexcontact's source, the Python executable and version, the user, the umask and the
  environment variables (all of them but those of the terminal session, ``VOLATILE``):
  another setting (``FLEXCONTACT_CFLAGS``, ``XDG_CACHE_HOME``, an edit of the code, a
  second virtual environment) finds no server, and the command runs in its own process as
  without one. ``FLEXCONTACT_SERVER=0`` never uses one.
- **Sent:** the arguments, the working folder, whether stdout and stderr are terminals and
  the terminal's width. The command runs in that folder with the server's environment,
  which is the client's (above); its output reaches the client's stdout and stderr as it
  is written (progress bars included), its exit status is the client's.
- **One command at a time.** A command that comes while another runs is answered "busy"
  and runs in its own process. Ctrl-C in the client interrupts the command in the server
  (``KeyboardInterrupt``, as in a process of its own); the server goes on.
- **Ends** after ``idle`` seconds without a command (``IDLE_S`` by default), on
  ``flexcontact server stop``, or on SIGTERM; its log is beside its socket
  (``server_dir``).

Only ``run`` goes to the server (sweeps and the reproduction start worker processes and
run for minutes: nothing to gain). The socket is a Unix socket in a folder only its user
may enter; there is no server where the platform has none (then every command runs in its
own process).
"""

from __future__ import annotations

import _thread
import contextlib
import hashlib
import io
import json
import os
import queue
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
import traceback
import warnings
from pathlib import Path

from ._source import PACKAGE_ROOT, package_hash
from ._x64 import ENVIRON

IDLE_S = 900.0
"""Seconds without a command after which a server ends (``flexcontact server start
--idle``)."""

VOLATILE = frozenset({
    "_", "PWD", "OLDPWD", "SHLVL", "COLUMNS", "LINES", "FLEXCONTACT_SERVER",
    "SSH_CLIENT", "SSH_CONNECTION", "SSH_TTY", "SSH_AUTH_SOCK", "TMUX", "TMUX_PANE", "STY",
    "WINDOWID", "TERM_SESSION_ID", "ITERM_SESSION_ID", "KITTY_WINDOW_ID", "XDG_SESSION_ID",
    "PS1", "PS2", "PROMPT_COMMAND", "HISTFILE", "HISTSIZE", "HISTCONTROL"})
"""Environment variables that do not choose the server (they name a terminal session, a
shell's state or the terminal's size, which the client sends with each command)."""

_FRAME = struct.Struct(">cI")  # kind, length
_MAX_REQUEST = 1 << 20


def available() -> bool:
    """Whether this platform has Unix sockets (else there is never a server)."""
    return hasattr(socket, "AF_UNIX")


def _umask() -> int:
    mask = os.umask(0o077)
    os.umask(mask)
    return mask


def environment_key(env=None) -> str:
    """The hash that names the server of an environment (see the module's docstring);
    ``env`` defaults to this process's environment as it started (``_x64.ENVIRON``:
    importing JAX sets variables of its own)."""
    env = ENVIRON if env is None else env
    kept = sorted((k, v) for k, v in env.items() if k not in VOLATILE)
    text = json.dumps([package_hash(), sys.executable, sys.version, os.getuid(), _umask(),
                       kept])
    return hashlib.sha256(text.encode()).hexdigest()[:24]


def server_dir(env=None) -> Path:
    """The folder of the servers' sockets and logs: ``$XDG_RUNTIME_DIR/flexcontact``, else
    ``~/.cache/flexcontact/server`` (``XDG_CACHE_HOME``), else (a socket path longer than
    Unix sockets allow) a folder of this user's in the temporary folder."""
    env = ENVIRON if env is None else env
    runtime = env.get("XDG_RUNTIME_DIR")
    if runtime:
        folder = Path(runtime) / "flexcontact"
    else:
        cache = env.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
        folder = Path(cache) / "flexcontact" / "server"
    if len(str(folder)) > 70:  # the socket's name adds 30 characters; the limit is 107
        folder = Path(tempfile.gettempdir()) / f"flexcontact-{os.getuid()}"
    return folder


def socket_path(env=None) -> Path:
    """Where the server of this environment listens."""
    return server_dir(env) / f"fc-{environment_key(env)}.sock"


def _private_dir(folder: Path) -> None:
    """Create ``folder`` for this user only; refuse one that another user owns or that
    others may enter."""
    folder.mkdir(mode=0o700, parents=True, exist_ok=True)
    st = folder.stat()
    if st.st_uid != os.getuid() or st.st_mode & 0o077:
        raise OSError(f"the server folder {folder} must belong to this user and be closed to "
                      f"others (mode {st.st_mode & 0o777:o})")


# ----- frames: one byte of kind, four of length, the payload ---------------------------

def _send(sock, kind: bytes, payload: bytes = b"") -> None:
    sock.sendall(_FRAME.pack(kind, len(payload)) + payload)


def _recv_exact(sock, n: int) -> bytes | None:
    chunks, left = [], n
    while left:
        chunk = sock.recv(left)
        if not chunk:
            return None
        chunks.append(chunk)
        left -= len(chunk)
    return b"".join(chunks)


def _recv(sock, limit: int | None = None):
    """(kind, payload) of the next frame, or None where the other end closed; OSError for
    a payload over ``limit`` bytes."""
    head = _recv_exact(sock, _FRAME.size)
    if head is None:
        return None
    kind, length = _FRAME.unpack(head)
    if limit is not None and length > limit:
        raise OSError(f"a request of {length} bytes (at most {limit})")
    payload = _recv_exact(sock, length) if length else b""
    return None if payload is None else (kind, payload)


def _ask(op: str, path: Path, timeout: float = 5.0) -> dict | None:
    """The answer of the server at ``path`` to ``op`` ("status", "stop"), or None where
    none listens."""
    if not available() or not path.exists():
        return None
    try:
        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as sock:
            sock.settimeout(timeout)
            sock.connect(str(path))
            _send(sock, b"q", json.dumps({"op": op}).encode())
            frame = _recv(sock)
    except OSError:
        return None
    return None if frame is None else json.loads(frame[1])


def status(env=None) -> dict | None:
    """The running server's pid, start time, idle limit and commands served, or None."""
    return _ask("status", socket_path(env))


def stop(env=None) -> dict | None:
    """Ask the server to end (after the command it runs); its status, or None if none."""
    return _ask("stop", socket_path(env))


def start(idle: float = IDLE_S, timeout: float = 120.0) -> dict:
    """Start the server of this environment (or find it running) and return its status.

    The server is ``python -m flexcontact._server`` in a session of its own, its output in
    a log beside the socket. Raises ``RuntimeError`` (with the log's end) where it does not
    answer within ``timeout`` seconds."""
    if not available():
        raise RuntimeError("this platform has no Unix sockets: no server can run here")
    running = status()
    if running is not None:
        return {**running, "already": True}
    path = socket_path()
    _private_dir(path.parent)
    log = path.with_suffix(".log")
    # the package this process runs, first on the server's path
    env = dict(ENVIRON)
    env["PYTHONPATH"] = os.pathsep.join(
        [str(PACKAGE_ROOT.parent)] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
    with open(log, "ab") as log_file:
        proc = subprocess.Popen(
            [sys.executable, "-m", "flexcontact._server", "--socket", str(path),
             "--idle", repr(float(idle))],
            stdin=subprocess.DEVNULL, stdout=log_file, stderr=log_file, env=env,
            cwd=str(PACKAGE_ROOT.parent), start_new_session=True)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        answer = status()
        if answer is not None:
            return answer
        if proc.poll() is not None:
            break
        time.sleep(0.1)
    tail = log.read_text(errors="replace")[-2000:] if log.exists() else ""
    if proc.poll() is None:
        proc.terminate()
    raise RuntimeError(f"the flexcontact server did not start (its log, {log}, ends with):\n"
                       f"{tail}")


# ----- the client: the console script ----------------------------------------------------

def _columns() -> int | None:
    for stream in (sys.stdout, sys.stderr):
        try:
            return os.get_terminal_size(stream.fileno()).columns
        except (OSError, ValueError, AttributeError):
            continue
    return None


def _isatty(stream) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):
        return False


def run_in_server(argv: list[str]) -> int | None:
    """Run ``flexcontact ARGV`` in this environment's server; its exit status, or None
    where there is no server, it is busy, or it cannot be reached (then the caller runs
    the command itself)."""
    if os.environ.get("FLEXCONTACT_SERVER", "1") == "0" or not available():
        return None
    path = socket_path()
    if not path.exists():
        return None
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        sock.settimeout(10.0)
        sock.connect(str(path))
        request = {"op": "run", "argv": list(argv), "cwd": os.getcwd(),
                   "tty": [_isatty(sys.stdout), _isatty(sys.stderr)], "columns": _columns()}
        _send(sock, b"q", json.dumps(request).encode())
        first = _recv(sock)
        if first is None or first[0] != b"a":  # busy, or gone
            sock.close()
            return None
        sock.settimeout(None)
    except OSError:
        sock.close()
        return None
    return _relay(sock)


def _relay(sock) -> int:
    """Print the server's output frames; its exit status (1 if it went away, 130 on
    Ctrl-C, which interrupts the command there)."""
    outs = {b"o": sys.stdout, b"e": sys.stderr}
    try:
        while True:
            frame = _recv(sock)
            if frame is None:
                print("error: the flexcontact server ended during the command (its log is "
                      f"in {server_dir()})", file=sys.stderr, flush=True)
                return 1
            kind, payload = frame
            if kind == b"x":
                return int(payload)
            stream = outs.get(kind)
            if stream is not None:
                stream.buffer.write(payload) if hasattr(stream, "buffer") else \
                    stream.write(payload.decode(errors="replace"))
                stream.flush()
    except KeyboardInterrupt:
        return 130  # closing the socket interrupts the command in the server
    finally:
        sock.close()


def main() -> None:
    """The ``flexcontact`` console script: ``run`` goes to the server of this environment
    where one runs (``flexcontact server start``), everything else to ``flexcontact.cli``."""
    argv = sys.argv[1:]
    if argv[:1] == ["run"]:
        code = run_in_server(argv)
        if code is not None:
            sys.exit(code)
    from .cli import main as cli_main  # JAX and Typer: only where the command runs here

    cli_main()


# ----- the server ------------------------------------------------------------------------

class _Channel(io.TextIOBase):
    """A text stream whose writes go to the client as frames of one kind."""

    def __init__(self, sock, kind: bytes, tty: bool, lock: threading.Lock):
        self._sock, self._kind, self._tty, self._lock = sock, kind, tty, lock
        self.broken = False

    def writable(self) -> bool:
        return True

    def isatty(self) -> bool:
        return self._tty

    def write(self, text: str) -> int:
        if text and not self.broken:
            try:
                with self._lock:
                    _send(self._sock, self._kind, text.encode())
            except OSError:
                self.broken = True  # the client is gone; the command goes on to its end
        return len(text)

    @property
    def encoding(self) -> str:
        return "utf-8"


class _Server:
    """The state of a server: its requests, the command that runs, what it served."""

    def __init__(self, path: Path, idle: float, cli):
        self.path, self.idle, self.cli = path, idle, cli
        self.started = time.time()
        self.served = 0
        self.busy = False
        self.stopping = False
        self.requests: queue.Queue = queue.Queue()
        self.lock = threading.Lock()
        self.running = None  # the connection of the command that runs

    def status(self) -> dict:
        return {"pid": os.getpid(), "socket": str(self.path), "started": self.started,
                "idle_s": self.idle, "served": self.served, "busy": self.busy}

    # the listening thread: answers status and stop, hands commands to the main thread
    def listen(self, sock) -> None:
        while not self.stopping:
            try:
                conn, _ = sock.accept()
            except OSError:
                return
            try:
                conn.settimeout(10.0)
                frame = _recv(conn, _MAX_REQUEST)
                request = json.loads(frame[1]) if frame and frame[0] == b"q" else {}
            except (OSError, ValueError):
                conn.close()
                continue
            op = request.get("op")
            try:
                if op == "status":
                    _send(conn, b"s", json.dumps(self.status()).encode())
                elif op == "stop":
                    self.stopping = True
                    _send(conn, b"s", json.dumps(self.status()).encode())
                    self.requests.put(None)
                elif op == "run":
                    with self.lock:
                        take = not self.busy and not self.stopping
                        self.busy = self.busy or take
                    if take:
                        conn.settimeout(None)
                        _send(conn, b"a")
                        self.requests.put((conn, request))
                        continue
                    _send(conn, b"b")
            except OSError:
                pass
            conn.close()

    def watch(self, conn) -> None:
        """Interrupt the command where its client goes away (Ctrl-C)."""
        try:
            while conn.recv(1):
                pass
        except OSError:
            pass
        with self.lock:
            if self.running is conn:
                self.running = None
                _thread.interrupt_main()

    def serve(self) -> None:
        last = time.monotonic()
        while not self.stopping:
            try:
                item = self.requests.get(timeout=max(0.1, self.idle - (time.monotonic() - last)))
            except queue.Empty:
                if time.monotonic() - last >= self.idle:
                    return
                continue
            except KeyboardInterrupt:  # a late interrupt of a command that had ended
                continue
            if item is None:
                return
            conn, request = item
            try:
                code = self.run(conn, request)
                try:
                    _send(conn, b"x", str(code).encode())
                except OSError:
                    pass
            except KeyboardInterrupt:
                pass
            finally:
                with self.lock:
                    self.running = None
                    self.busy = False
                conn.close()
                self.served += 1
                self.prestart()
                last = time.monotonic()

    def prestart(self) -> None:
        """Figure workers for the next command, started now (their Matplotlib imported
        while the server waits)."""
        try:
            self.cli._drawing.prestart()
        except Exception:  # noqa: BLE001  (the command starts its own then)
            traceback.print_exc()

    def run(self, conn, request) -> int:
        """Run one command of a client in its folder, its output sent as it comes; its
        exit status."""
        cli = self.cli
        tty_out, tty_err = (bool(x) for x in request.get("tty", (False, False)))
        wlock = threading.Lock()
        out = _Channel(conn, b"o", tty_out, wlock)
        err = _Channel(conn, b"e", tty_err, wlock)
        with self.lock:
            self.running = conn
        threading.Thread(target=self.watch, args=(conn,), daemon=True).start()
        cwd = os.getcwd()
        try:
            os.chdir(request["cwd"])
            with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err), \
                    warnings.catch_warnings():
                # each command shows its warnings, as in a new process (a filter change
                # clears the modules' records of the warnings already shown)
                warnings.simplefilter("default", append=True)
                width = request.get("columns")
                cli.new_consoles(width=width)
                try:
                    cli.app(args=list(request["argv"]), prog_name="flexcontact",
                            standalone_mode=True)
                    return 0
                except SystemExit as exc:
                    return _exit_code(exc.code)
                except KeyboardInterrupt:
                    print("interrupted", file=sys.stderr)
                    return 130
                except Exception:  # noqa: BLE001  (printed as a process of its own would)
                    traceback.print_exc()
                    return 1
        except OSError as exc:
            err.write(f"error: {exc}\n")
            return 1
        finally:
            os.chdir(cwd)


def _exit_code(code) -> int:
    if code is None:
        return 0
    if isinstance(code, int):
        return code
    print(code, file=sys.stderr)
    return 1


def _serve(path: Path, idle: float) -> None:
    from . import cli  # noqa: PLC0415  (JAX, Equinox, the scenarios: before listening)

    server = _Server(path, idle, cli)
    _private_dir(path.parent)
    if _ask("status", path) is not None:
        print(f"a server already listens at {path}", flush=True)
        return
    with contextlib.suppress(FileNotFoundError):
        path.unlink()  # a socket left by a server that died
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    sock.bind(str(path))
    sock.listen(8)
    inode = path.stat().st_ino
    signal.signal(signal.SIGTERM, lambda *_: server.requests.put(None))
    print(f"flexcontact server {os.getpid()} listening at {path} (idle limit {idle:g} s)",
          flush=True)
    server.prestart()
    threading.Thread(target=server.listen, args=(sock,), daemon=True).start()
    try:
        server.serve()
    finally:
        server.stopping = True
        with contextlib.suppress(OSError):
            if path.stat().st_ino == inode:
                path.unlink()
        sock.close()
        print(f"flexcontact server {os.getpid()} ended after {server.served} command(s)",
              flush=True)


if __name__ == "__main__":
    import argparse

    parser = argparse.ArgumentParser(prog="python -m flexcontact._server")
    parser.add_argument("--socket", required=True)
    parser.add_argument("--idle", type=float, default=IDLE_S)
    args = parser.parse_args()
    _serve(Path(args.socket), args.idle)

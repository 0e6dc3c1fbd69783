"""A resident process for ``flexcontact run``: ``flexcontact server start``.

A new process spends most of a warm ``flexcontact run`` importing JAX, Equinox and
flexcontact (about 1.7 s of 4 on a 2-core machine) and loading its compiled programs.
``flexcontact server start`` starts a process that has done so and stays; a later
``flexcontact run`` (the console script, ``flexcontact._entry``, which imports neither
JAX nor Typer) hands the command to it and exits with its status. The server keeps what
a process keeps between two ``simulate`` calls (traced programs, loaded C objects), so
that a run of a structure it has run before starts at once.

- **Found only by a client in the same environment.** The socket's name is a hash of
  flexcontact's files, the install (the ``sys.path`` folders' modification times: an
  upgrade of a dependency is another install), the Python executable, version, flags and
  ``-W`` / ``-X`` options, the user, the umask and the environment variables as the
  process found them (``_x64.ENVIRON``), but those of the terminal session (``VOLATILE``)
  and those that flexcontact and JAX set for themselves (``SET_BY_IMPORTS``). Another
  setting (``FLEXCONTACT_CFLAGS``, ``XDG_CACHE_HOME``, an edit of the code) finds no
  server, and the command runs in its own process as without one.
  ``FLEXCONTACT_SERVER=0`` never uses one.
- **The command runs as in the client's process.** The client passes its standard input,
  output and error (the file descriptors themselves), its working folder and its values of
  the ``VOLATILE`` variables; the server runs the command on them, so that what it writes
  (progress bars, warnings, the C compiler's and the figure workers' messages) goes to the
  client's terminal as from a process of its own, and the client exits with its status.
- **One command at a time.** A command that comes while another runs is answered "busy"
  and runs in its own process. Ctrl-C in the client interrupts the command in the server
  (``KeyboardInterrupt``, as in a process of its own) and the client waits until it has
  ended; a second Ctrl-C leaves at once.
- **Ends** after ``idle`` seconds without a command (``IDLE_S`` by default), on
  ``flexcontact server stop`` or on SIGTERM (after the command it runs); its log is
  beside its socket (``server_dir``).
- **Only its user.** The socket is in a folder only its user may enter (the client checks
  it), the socket file is the user's only, and both ends check the other's user id where
  the platform tells it (``SO_PEERCRED``). One server per socket: it holds a lock file for
  its life.

Only ``run`` goes to the server (sweeps and the reproduction start worker processes and
run for minutes: nothing to gain). State that a process keeps for its life is kept across
commands (a C compile that failed is not tried again, a warning about the JAX version is
shown once). There is no server where the platform has no Unix sockets or cannot pass
file descriptors (then every command runs in its own process).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import socket
import stat
import struct
import sys
import time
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
"""Environment variables that do not choose the server: they name a terminal session, a
shell's state or the terminal's size. The client sends its values with each command,
which runs with them."""

SET_BY_IMPORTS = {
    "JAX_ENABLE_X64": None, "TF_CPP_MIN_LOG_LEVEL": "1", "TPU_SKIP_MDS_QUERY": "1",
    "GRPC_VERBOSITY": "ERROR", "TPU_ML_PLATFORM": "JAX", "TPU_ML_PLATFORM_VERSION": None,
    "ENABLE_RUNTIME_UPTIME_TELEMETRY": "1", "TENSORSTORE_CURL_LOW_SPEED_TIME_SECONDS": "60",
    "TENSORSTORE_CURL_LOW_SPEED_LIMIT_BYTES": "256"}
"""Variables that importing flexcontact (64-bit floats, forced whatever the value: None)
or JAX (its logging and accelerator defaults, set where absent) puts into the
environment, with the value it sets: a child of a process that imported them has them,
its parent's shell does not. That value counts as no value in the key; another one (a
user's ``TF_CPP_MIN_LOG_LEVEL=0``) counts."""

_FRAME = struct.Struct(">cI")  # kind, length
_MAX_REQUEST = 1 << 20
_SOCKET_PATH_MAX = 100  # bytes; Unix sockets allow 107 on Linux, 103 on macOS


def available() -> bool:
    """Whether this platform has Unix sockets that pass file descriptors (else there is
    never a server)."""
    return hasattr(socket, "AF_UNIX") and hasattr(socket, "send_fds")


def _umask() -> int:
    mask = os.umask(0o077)
    os.umask(mask)
    return mask


def _install_stamp() -> list:
    """The folders Python imports from (but the first: the script's or the working
    folder) with their modification times: installing or upgrading a package changes the
    entries of its folder."""
    stamp = []
    for entry in sys.path[1:]:
        try:
            stamp.append([entry, os.stat(entry).st_mtime_ns])
        except OSError:
            continue
    return stamp


def environment_key(env=None) -> str:
    """The hash that names the server of an environment (see the module's docstring);
    ``env`` defaults to this process's environment as it started (``_x64.ENVIRON``)."""
    env = ENVIRON if env is None else env
    kept = sorted((k, v) for k, v in env.items() if k not in VOLATILE and not (
        k in SET_BY_IMPORTS and SET_BY_IMPORTS[k] in (None, v)))
    text = json.dumps([package_hash(), _install_stamp(), sys.executable, sys.version,
                       list(sys.flags), sys.warnoptions, sorted(sys._xoptions.items()),
                       os.getuid(), _umask(), kept], default=str)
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
    if len(os.fsencode(str(folder))) > _SOCKET_PATH_MAX - 33:  # "/fc-<24 hex>.sock"
        import tempfile  # noqa: PLC0415  (rare; the client imports little)

        folder = Path(tempfile.gettempdir()) / f"flexcontact-{os.getuid()}"
    return folder


def socket_path(env=None) -> Path:
    """Where the server of this environment listens."""
    return server_dir(env) / f"fc-{environment_key(env)}.sock"


def _private(folder: Path) -> bool:
    """Whether ``folder`` is a folder (not a link) of this user's that others may not
    enter."""
    try:
        st = os.lstat(folder)
    except OSError:
        return False
    return stat.S_ISDIR(st.st_mode) and st.st_uid == os.getuid() and not st.st_mode & 0o077


def _private_dir(folder: Path) -> None:
    """Create ``folder`` for this user only; OSError for one that another user owns, a
    link, or one that others may enter."""
    folder.mkdir(mode=0o700, parents=True, exist_ok=True)
    if not _private(folder):
        st = os.lstat(folder)
        raise OSError(f"the server folder {folder} must be a folder of this user's, closed "
                      f"to others (owner {st.st_uid}, mode {st.st_mode & 0o777:o})")


def _peer_is_us(sock) -> bool:
    """Whether the other end of ``sock`` runs as this user (True where the platform does
    not say: the folder's mode is then the only guard)."""
    option = getattr(socket, "SO_PEERCRED", None)
    if option is None:
        return True
    try:
        _, uid, _ = struct.unpack("3i", sock.getsockopt(socket.SOL_SOCKET, option,
                                                        struct.calcsize("3i")))
    except OSError:
        return False
    return uid == os.getuid()


# ----- frames: one byte of kind, four of length, the payload ---------------------------

def _frame(kind: bytes, payload: bytes = b"") -> bytes:
    return _FRAME.pack(kind, len(payload)) + payload


def _send(sock, kind: bytes, payload: bytes = b"") -> None:
    sock.sendall(_frame(kind, payload))


def _recv_exact(sock, n: int, head: bytes = b"") -> bytes | None:
    chunks, left = [head], n - len(head)
    while left > 0:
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
        raise OSError(f"a frame of {length} bytes (at most {limit})")
    payload = _recv_exact(sock, length) if length else b""
    return None if payload is None else (kind, payload)


def _read_request(conn) -> tuple[object, list[int]]:
    """(the request, the file descriptors that came with it) of a client's first frame."""
    data, fds, _, _ = socket.recv_fds(conn, _FRAME.size + 4096, 3)
    try:
        head = _recv_exact(conn, _FRAME.size, data[:_FRAME.size])
        if head is None:
            raise OSError("the client closed before its request")
        kind, length = _FRAME.unpack(head)
        if kind != b"q" or length > _MAX_REQUEST:
            raise OSError(f"not a request (kind {kind!r}, {length} bytes)")
        payload = _recv_exact(conn, length, data[_FRAME.size:_FRAME.size + length])
        if payload is None:
            raise OSError("the client closed during its request")
        return json.loads(payload), fds
    except BaseException:
        _close_all(fds)
        raise


def _close_all(fds) -> None:
    for fd in fds:
        with contextlib.suppress(OSError):
            os.close(fd)


def _connect(path: Path, timeout: float):
    """A socket connected to a server of this user's at ``path``, or None (no server
    there, another user's, or a folder others may enter). OSError on the way is None."""
    if not available() or not _private(path.parent) or not path.exists():
        return None
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        sock.settimeout(timeout)
        sock.connect(str(path))
        if _peer_is_us(sock):
            return sock
    except OSError:
        pass
    sock.close()
    return None


def _ask(op: str, path: Path, timeout: float = 5.0) -> dict | None:
    """The answer of the server at ``path`` to ``op`` ("status", "stop"), or None where
    none listens."""
    sock = _connect(path, timeout)
    if sock is None:
        return None
    try:
        with sock:
            _send(sock, b"q", json.dumps({"op": op}).encode())
            frame = _recv(sock, _MAX_REQUEST)
    except OSError:
        return None
    if frame is None or frame[0] != b"s":
        return None
    return json.loads(frame[1])


def status(env=None) -> dict | None:
    """The running server's pid, socket, start time, idle limit, commands served, whether
    it is busy or stopping; None where none runs in this environment."""
    return _ask("status", socket_path(env))


def stop(env=None) -> dict | None:
    """Ask the server to end (after the command it runs); its status, or None if none."""
    return _ask("stop", socket_path(env))


def start(idle: float = IDLE_S, timeout: float = 120.0) -> dict:
    """Start the server of this environment (or find it running) and return its status.

    The server is ``flexcontact._server_process.main`` in a Python with this
    interpreter's flags and environment, in a session of its own, its output in a log
    beside the socket. Raises ``RuntimeError`` (with the log's end) where it does not
    answer within ``timeout`` seconds."""
    import subprocess  # noqa: PLC0415  (the client imports little)

    if not available():
        raise RuntimeError("this platform cannot pass file descriptors over Unix sockets: "
                           "no server can run here")
    path = socket_path()
    running = _ask("status", path)
    if running is not None:
        return {**running, "already": True}
    _private_dir(path.parent)
    log = path.with_suffix(".log")
    flags = getattr(subprocess, "_args_from_interpreter_flags", list)()
    # the package this process runs, first on the server's path (its environment is this
    # process's as it started)
    root = str(PACKAGE_ROOT.parent)
    boot = (f"import sys; sys.path.insert(0, {root!r}) if {root!r} not in sys.path "
            "else None; from flexcontact._server_process import main; main()")
    with open(log, "ab") as log_file:
        proc = subprocess.Popen(
            [sys.executable, *flags, "-P", "-c", boot, "--socket", str(path),
             "--idle", repr(float(idle))],
            stdin=subprocess.DEVNULL, stdout=log_file, stderr=log_file, env=dict(ENVIRON),
            cwd=str(path.parent), start_new_session=True)
    deadline, ended = time.monotonic() + timeout, None
    while time.monotonic() < deadline:
        answer = _ask("status", path)
        if answer is not None:  # this one, or another started at the same time
            return answer
        if proc.poll() is not None:
            ended = time.monotonic() if ended is None else ended
            if time.monotonic() - ended > 2.0:
                break
        time.sleep(0.1)
    tail = log.read_text(errors="replace")[-2000:] if log.exists() else ""
    if proc.poll() is None:
        proc.terminate()
    raise RuntimeError(f"the flexcontact server did not start (its log, {log}, ends with):\n"
                       f"{tail}")


# ----- the client: the console script ----------------------------------------------------

def _standard_fds() -> list[int] | None:
    try:
        for fd in (0, 1, 2):
            os.fstat(fd)
    except OSError:
        return None
    return [0, 1, 2]


def run_in_server(argv: list[str]) -> int | None:
    """Run ``flexcontact ARGV`` in this environment's server; its exit status, or None
    where there is no server, it is busy, or it cannot be reached (then the caller runs
    the command itself)."""
    if os.environ.get("FLEXCONTACT_SERVER", "1") == "0" or not available():
        return None
    folder, fds = server_dir(), _standard_fds()
    # no server at all (the usual case): no hash of the package to compute
    if fds is None or not _private(folder) or not any(folder.glob("fc-*.sock")):
        return None
    try:
        cwd = os.getcwd()
    except OSError:  # a working folder that was removed: the command runs here
        return None
    request = {"op": "run", "argv": list(argv), "cwd": cwd,
               "env": {k: v for k, v in os.environ.items() if k in VOLATILE}}
    sock = _connect(socket_path(), 10.0)
    if sock is None:
        return None
    try:
        socket.send_fds(sock, [_frame(b"q", json.dumps(request).encode())], fds)
        first = _recv(sock, _MAX_REQUEST)
        if first is None or first[0] != b"a":  # busy, or gone
            return None
        sock.settimeout(None)
        return _wait(sock)
    except KeyboardInterrupt:
        return 130  # before the command started
    except OSError:
        return None
    finally:
        sock.close()


def _wait(sock) -> int:
    """The command's exit status; 1 where the server went away. A Ctrl-C is sent on (the
    command then ends as it does on a Ctrl-C of its own); a second one leaves at once."""
    interrupted = False
    while True:
        try:
            frame = _recv(sock, _MAX_REQUEST)
        except KeyboardInterrupt:
            if interrupted:
                return 130
            interrupted = True
            with contextlib.suppress(OSError):
                _send(sock, b"i")
            continue
        except OSError:
            frame = None
        if frame is None:
            print("error: the flexcontact server ended during the command (its log is in "
                  f"{server_dir()})", file=sys.stderr, flush=True)
            return 1
        if frame[0] == b"x":
            return int(frame[1])

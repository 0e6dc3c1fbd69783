"""The resident server's process (``main``, started by ``flexcontact server start``): it
imports flexcontact's command line once and runs the ``run`` commands of its clients on
their own streams, one at a time (the contract is ``flexcontact._server``'s docstring)."""

from __future__ import annotations

import contextlib
import json
import os
import queue
import signal
import socket
import sys
import threading
import time
import traceback
import warnings
from pathlib import Path

from ._server import (
    IDLE_S,
    VOLATILE,
    _close_all,
    _peer_is_us,
    _private_dir,
    _read_request,
    _recv,
    _send,
)


def _os_string(text: str) -> bool:
    """Whether ``text`` can be a path or an environment value here (no NUL, encodable)."""
    if "\0" in text:
        return False
    try:
        os.fsencode(text)
    except UnicodeError:
        return False
    return True


#: Seconds an interrupt waits for the command to leave an import (``_Server.interrupt``).
IMPORT_PATIENCE = 5.0
#: Seconds after a ``KeyboardInterrupt`` before another is sent to a command that still
#: runs (``_Server.interrupt``: the first was dropped, or the command ignored it).
RESEND_AFTER = 0.5


def _importing(frame) -> bool:
    """Whether ``frame`` or a frame that called it is Python's import machinery."""
    while frame is not None:
        if frame.f_code.co_filename.startswith("<frozen importlib._bootstrap"):
            return True
        frame = frame.f_back
    return False


def _run_problem(request, fds) -> str | None:
    """What is wrong with a ``run`` request (None: nothing)."""
    argv, cwd, env = request.get("argv"), request.get("cwd"), request.get("env", {})
    if not (isinstance(argv, list) and argv[:1] == ["run"]
            and all(isinstance(a, str) for a in argv)):
        return "argv must be a list of strings starting with 'run'"
    if not (isinstance(cwd, str) and os.path.isabs(cwd) and _os_string(cwd)):
        return "cwd must be an absolute path"
    if not (isinstance(env, dict) and all(k in VOLATILE and isinstance(v, str)
                                          and _os_string(v) for k, v in env.items())):
        return f"env must map some of {sorted(VOLATILE)} to strings"
    if len(fds) != 3:
        return "a run request comes with the client's stdin, stdout and stderr"
    return None


class _Server:
    """The state of a server: its requests, the command that runs, what it served."""

    def __init__(self, path: Path, idle: float, cli, drawing, log=None):
        self.path, self.idle, self.cli, self.drawing = path, idle, cli, drawing
        self.log = sys.stderr if log is None else log  # not the client's, during a command
        self.home = str(path.parent)  # the working folder between commands
        self.started = time.time()
        self.served = 0
        self.busy = False
        self.stopping = False
        self.requests: queue.SimpleQueue = queue.SimpleQueue()  # put() is reentrant
        self.lock = threading.Lock()
        self.running = None  # the connection of the command that runs
        self.interruptible = False  # a SIGINT is a KeyboardInterrupt (in a command only)
        self.declined = False  # on_sigint left one for later (inside an import)
        self.raised = None  # when on_sigint last raised KeyboardInterrupt

    def status(self) -> dict:
        return {"pid": os.getpid(), "socket": str(self.path), "started": self.started,
                "idle_s": self.idle, "served": self.served, "busy": self.busy,
                "stopping": self.stopping}

    def stop(self) -> None:
        self.stopping = True
        self.requests.put(None)

    # ---- the listening thread: one short thread per connection
    def listen(self, sock) -> None:
        while True:
            try:
                conn, _ = sock.accept()
            except OSError:  # the socket was closed: the server ends
                return
            threading.Thread(target=self.answer, args=(conn,), daemon=True).start()

    def answer(self, conn) -> None:
        """Answer status and stop; hand a run to the main thread (or answer busy)."""
        fds: list[int] = []
        try:
            if not _peer_is_us(conn):
                return
            conn.settimeout(10.0)
            try:
                request, fds = _read_request(conn)
            except ValueError as exc:  # not JSON
                _send(conn, b"e", f"the request is not JSON ({exc})".encode())
                return
            op = request.get("op") if isinstance(request, dict) else None
            if op in ("status", "stop"):
                if op == "stop":
                    self.stop()
                _send(conn, b"s", json.dumps(self.status()).encode())
            elif op == "run":
                problem = _run_problem(request, fds)
                if problem is not None:
                    _send(conn, b"e", problem.encode())
                    return
                with self.lock:
                    take = not self.busy and not self.stopping
                    self.busy = self.busy or take
                if not take:
                    _send(conn, b"b")
                    return
                try:
                    conn.settimeout(None)
                    _send(conn, b"a")
                except OSError:
                    with self.lock:
                        self.busy = False
                    raise
                self.requests.put((conn, request, fds))
                conn, fds = None, []  # the main thread's now
            else:
                _send(conn, b"e", f"unknown request {request!r:.200}".encode())
        except Exception:  # noqa: BLE001  (a bad client: logged, the server goes on)
            traceback.print_exc(file=self.log)
            self.log.flush()
        finally:
            _close_all(fds)
            if conn is not None:
                conn.close()

    def watch(self, conn) -> None:
        """Interrupt the command on the client's Ctrl-C, or where the client goes away: a
        SIGINT to the main thread (it wakes a blocking call, as a Ctrl-C does), which
        ``on_sigint`` turns into ``KeyboardInterrupt`` while the command runs."""
        while True:
            try:
                frame = _recv(conn, 16)
            except OSError:
                frame = None
            if frame is None or frame[0] == b"i":
                break
        with self.lock:
            if self.running is not conn:
                return
            self.running = None
            command = self.served  # the commands served before this one
        self.interrupt(command)

    def interrupt(self, command: int) -> None:
        """SIGINT to the main thread until the command (the one after ``command``
        commands) has ended. Each is sent while the main thread is outside an import
        (checked every 20 ms): a module whose import is interrupted stays half-initialised
        in the process, and its next import fails (a dialect of jaxlib already
        registered). After ``IMPORT_PATIENCE`` s inside imports, it is sent anyway, and
        the server stops after the command (its modules may be half-initialised).
        Another is sent where ``on_sigint`` left one for later (inside an import), and
        where the command still runs ``RESEND_AFTER`` s after a ``KeyboardInterrupt``
        (one raised in a finalizer, a weakref's callback, is dropped by Python)."""
        main = threading.main_thread().ident
        start, sent = time.monotonic(), False
        while True:
            with self.lock:  # (a next command sets interruptible under the lock)
                if not self.interruptible or self.served != command:
                    return
                now = time.monotonic()
                patient = now - start < IMPORT_PATIENCE
                due = not sent or self.declined or (
                    self.raised is not None and now - self.raised > RESEND_AFTER)
                if due and not (patient and _importing(sys._current_frames().get(main))):
                    if not patient and not self.stopping:
                        self.stopping = True
                        print("a command interrupted inside an import: the server stops "
                              "after it", file=self.log)
                    self.declined, self.raised, sent = False, None, True
                    signal.pthread_kill(main, signal.SIGINT)
            time.sleep(0.02)

    def on_sigint(self, signum, frame) -> None:
        """The server's SIGINT handler: ``KeyboardInterrupt`` in a command only (one that
        comes after its command has ended is dropped), and not inside an import, unless
        ``interrupt`` has waited for it too long (``interrupt`` sends another)."""
        if not self.interruptible:
            return
        if _importing(frame) and not self.stopping:
            self.declined = True  # (a race: sent as the main thread entered an import)
            return
        self.raised = time.monotonic()
        raise KeyboardInterrupt

    # ---- the main thread: the commands
    def serve(self) -> None:
        """Run the commands as they come; return on stop or after ``idle`` s without
        one (never with a command accepted and not yet run)."""
        last = time.monotonic()
        while True:
            with self.lock:
                if self.stopping and not self.busy:
                    return
            wait = 0.2 if self.stopping else max(0.1, self.idle - (time.monotonic() - last))
            try:
                item = self.requests.get(timeout=wait)
            except queue.Empty:
                with self.lock:
                    if not self.busy and time.monotonic() - last >= self.idle:
                        self.stopping = True
                continue
            if item is not None:
                self.handle(*item)
                last = time.monotonic()

    def handle(self, conn, request, fds) -> None:
        """Run a command, count it, send its status and free the server."""
        code = self.run(conn, request, fds)
        self.served += 1
        with contextlib.suppress(OSError):
            _send(conn, b"x", str(code).encode())
        conn.close()
        if not self.stopping:  # the next command's figure worker, in the server's folder
            with contextlib.suppress(Exception):
                self.drawing.prestart_between_commands()
        with self.lock:
            self.busy = False

    def run(self, conn, request, fds) -> int:
        """Run one command of a client on its standard streams, in its folder, with its
        session's variables; its exit status. Whatever happens to the command (its
        client's terminal closed, its folder gone), the server goes on."""
        with self.lock:
            self.running = conn
        threading.Thread(target=self.watch, args=(conn,), daemon=True).start()
        saved: dict = {}
        try:
            try:
                with self.lock:
                    self.interruptible, self.declined, self.raised = True, False, None
                return self.command(request, fds, saved)
            finally:
                self.interruptible = False
        except KeyboardInterrupt:  # outside Typer's own handling of it
            return 130
        except BaseException as exc:  # noqa: BLE001  (e.g. its terminal is gone)
            with contextlib.suppress(Exception):
                print(f"command {request.get('argv')!r} failed: {exc!r}", file=self.log)
            return exc.code if isinstance(exc, SystemExit) and isinstance(exc.code, int) \
                else 1
        finally:
            with self.lock:
                self.running = None
            self.leave(saved)
            _close_all(fds)
            fds.clear()

    def command(self, request, fds, saved) -> int:
        """``enter``, then the command line on the request's arguments; its status."""
        self.enter(request, fds, saved)
        with warnings.catch_warnings():
            # each command shows its warnings, as in a new process (a filter change
            # clears the modules' records of the warnings already shown)
            warnings.simplefilter("default", append=True)
            self.cli.new_consoles()
            try:
                self.cli.app(args=list(request["argv"]), prog_name="flexcontact",
                             standalone_mode=True)
                return 0
            except SystemExit as exc:
                return _exit_code(exc.code)
            except Exception:  # noqa: BLE001  (printed as a process of its own would)
                with contextlib.suppress(Exception):
                    traceback.print_exc()
                return 1

    def enter(self, request, fds: list, saved: dict) -> None:
        """Put the client's streams on 0, 1, 2 and its folder and variables in place,
        keeping in ``saved`` what ``leave`` puts back."""
        for stream in (sys.stdout, sys.stderr):
            with contextlib.suppress(Exception):
                stream.flush()
        saved["streams"] = (sys.stdout, sys.stderr)
        saved["env"] = {k: os.environ.get(k) for k in VOLATILE}
        saved["fds"] = [os.dup(i) for i in range(3)]
        for i, fd in enumerate(fds):
            os.dup2(fd, i)
        _close_all(fds)
        fds.clear()
        for k in VOLATILE:
            os.environ.pop(k, None)
        os.environ.update(request.get("env", {}))
        with contextlib.suppress(Exception):
            sys.stdout.reconfigure(line_buffering=os.isatty(1))
        try:
            os.chdir(request["cwd"])
        except OSError as exc:
            print(f"error: the working folder {request['cwd']!r} cannot be entered ({exc})",
                  file=sys.stderr, flush=True)
            raise SystemExit(1) from None

    def leave(self, saved: dict) -> None:
        """Undo what ``enter`` did (and end the figure workers that a failed command left
        started); every step on its own, so that one that fails does not keep the
        others from the server's state."""
        with contextlib.suppress(Exception):
            self.drawing.discard_prestarted(keep_between_commands=True)
        for stream in (sys.stdout, sys.stderr):
            with contextlib.suppress(Exception):
                stream.flush()
        if "streams" in saved:  # Typer wraps them after a broken pipe
            sys.stdout, sys.stderr = saved["streams"]
        fds, saved["fds"] = saved.get("fds", []), []
        for i, fd in enumerate(fds):
            with contextlib.suppress(OSError):
                os.dup2(fd, i)
        _close_all(fds)
        with contextlib.suppress(Exception):
            sys.stdout.reconfigure(line_buffering=False)
        for k, v in saved.get("env", {}).items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
        with contextlib.suppress(OSError):
            os.chdir(self.home)


def _exit_code(code) -> int:
    if code is None:
        return 0
    if isinstance(code, int):
        return code
    print(code, file=sys.stderr)
    return 1


def _serve(path: Path, idle: float) -> None:
    import fcntl  # noqa: PLC0415  (Unix only, as the server)

    from . import _drawing, cli  # noqa: PLC0415  (JAX, Equinox, the scenarios: first)

    _private_dir(path.parent)
    lock = os.open(path.with_suffix(".lock"), os.O_CREAT | os.O_RDWR, 0o600)
    try:
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        print(f"a server already listens at {path}", flush=True)
        return
    # the server's own messages: to its log (fds 1 and 2 are a client's during a command)
    log = os.fdopen(os.dup(2), "w", buffering=1)
    server = _Server(path, idle, cli, _drawing, log)
    with contextlib.suppress(FileNotFoundError):
        path.unlink()  # a socket left by a server that died (the lock is ours)
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    mask = os.umask(0o077)
    try:
        sock.bind(str(path))
    finally:
        os.umask(mask)
    sock.listen(16)
    os.chdir(server.home)
    # Ctrl-C reaches a command as a SIGINT from the watching thread (a server started
    # from a script may have it ignored: the handler is set here)
    signal.signal(signal.SIGINT, server.on_sigint)
    signal.signal(signal.SIGTERM, lambda *_: server.stop())
    print(f"flexcontact server {os.getpid()} listening at {path} (idle limit {idle:g} s)",
          file=log)
    with contextlib.suppress(Exception):  # the first command's figure workers
        _drawing.prestart_between_commands()
    threading.Thread(target=server.listen, args=(sock,), daemon=True).start()
    try:
        server.serve()
    finally:
        server.stopping = True
        with contextlib.suppress(OSError):
            path.unlink()
        sock.close()
        print(f"flexcontact server {os.getpid()} ended after {server.served} command(s)",
              file=log)
        os.close(lock)


def main(argv=None) -> None:
    """``--socket PATH [--idle S]``: run a server at PATH (``flexcontact._server.start``
    starts it)."""
    import argparse  # noqa: PLC0415  (only where a server starts)

    parser = argparse.ArgumentParser(prog="flexcontact server")
    parser.add_argument("--socket", required=True)
    parser.add_argument("--idle", type=float, default=IDLE_S)
    args = parser.parse_args(argv)
    _serve(Path(args.socket), args.idle)


if __name__ == "__main__":
    main()

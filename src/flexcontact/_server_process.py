"""The resident server's process (``python -m flexcontact._server_process``, started by
``flexcontact server start``): it imports flexcontact's command line once and runs the
``run`` commands of its clients on their own streams, one at a time (the contract is
``flexcontact._server``'s docstring)."""

from __future__ import annotations

import _thread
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


def _run_problem(request, fds) -> str | None:
    """What is wrong with a ``run`` request (None: nothing)."""
    argv, cwd, env = request.get("argv"), request.get("cwd"), request.get("env", {})
    if not (isinstance(argv, list) and argv[:1] == ["run"]
            and all(isinstance(a, str) for a in argv)):
        return "argv must be a list of strings starting with 'run'"
    if not (isinstance(cwd, str) and os.path.isabs(cwd)):
        return "cwd must be an absolute path"
    if not (isinstance(env, dict) and all(k in VOLATILE and isinstance(v, str)
                                          for k, v in env.items())):
        return f"env must map some of {sorted(VOLATILE)} to strings"
    if len(fds) != 3:
        return "a run request comes with the client's stdin, stdout and stderr"
    return None


def _uninterrupted(fn, *args):
    """``fn(*args)``, again where a late Ctrl-C of a command that had ended lands in it
    (``fn`` can run twice)."""
    while True:
        try:
            return fn(*args)
        except KeyboardInterrupt:
            continue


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
        """Interrupt the command on the client's Ctrl-C, or where the client goes away."""
        while True:
            try:
                frame = _recv(conn, 16)
            except OSError:
                frame = None
            if frame is None or frame[0] == b"i":
                break
        with self.lock:
            if self.running is conn:
                self.running = None
                _thread.interrupt_main()

    # ---- the main thread: the commands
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
            if item is not None:
                _uninterrupted(self.handle, item, {})
                last = time.monotonic()

    def handle(self, item, state: dict) -> None:
        """Run a command and answer its client, once (``state`` says how far it got, where
        a late Ctrl-C makes this run again)."""
        conn, request, fds = item
        if not state.get("started"):
            state["started"] = True
            try:
                state["code"] = self.run(conn, request, fds)
            except KeyboardInterrupt:
                state["code"] = 130
        state.setdefault("code", 130)
        self.finish(conn, state)

    def finish(self, conn, state: dict) -> None:
        """Count the command, send its status, free the server (once, however often a
        late interrupt makes this run again)."""
        with self.lock:
            self.running = None
        if not state.get("counted"):
            self.served += 1
            state["counted"] = True
        if not state.get("sent"):
            state["sent"] = True
            with contextlib.suppress(OSError):
                _send(conn, b"x", str(state["code"]).encode())
            conn.close()
        with self.lock:
            self.busy = False

    def run(self, conn, request, fds) -> int:
        """Run one command of a client on its standard streams, in its folder, with its
        session's variables; its exit status."""
        with self.lock:
            self.running = conn
        threading.Thread(target=self.watch, args=(conn,), daemon=True).start()
        saved: dict = {}
        try:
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
                    traceback.print_exc()
                    return 1
        finally:
            with self.lock:
                self.running = None
            _uninterrupted(self.leave, saved)
            _close_all(fds)
            fds.clear()

    def enter(self, request, fds: list, saved: dict) -> None:
        """Put the client's streams on 0, 1, 2 and its folder and variables in place,
        keeping in ``saved`` what ``leave`` puts back."""
        for stream in (sys.stdout, sys.stderr):
            with contextlib.suppress(Exception):
                stream.flush()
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
        """Undo ``enter`` (and end the figure workers a failed command left started)."""
        with contextlib.suppress(Exception):
            self.drawing.discard_prestarted()
        for stream in (sys.stdout, sys.stderr):
            with contextlib.suppress(Exception):
                stream.flush()
        if saved.get("fds"):
            for i, fd in enumerate(saved["fds"]):
                os.dup2(fd, i)
            _close_all(saved["fds"])
            saved["fds"] = []
        with contextlib.suppress(Exception):
            sys.stdout.reconfigure(line_buffering=False)
        for k, v in saved.get("env", {}).items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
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
    # Ctrl-C reaches a command through interrupt_main, which needs Python's own handler
    # (a server started from a script may have SIGINT ignored)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, lambda *_: server.stop())
    print(f"flexcontact server {os.getpid()} listening at {path} (idle limit {idle:g} s)",
          file=log)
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


if __name__ == "__main__":
    import argparse

    parser = argparse.ArgumentParser(prog="python -m flexcontact._server_process")
    parser.add_argument("--socket", required=True)
    parser.add_argument("--idle", type=float, default=IDLE_S)
    args = parser.parse_args()
    _serve(Path(args.socket), args.idle)

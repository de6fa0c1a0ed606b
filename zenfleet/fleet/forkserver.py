"""A fork server for robot processes: the robot's imports and compiled kernels loaded once, each robot forked.

Ten robots that each import numpy, numba and zenoh and load their kernels cost ~0.5 s of CPU apiece, all at
start-up, on a machine that may have two cores; forked from one process that did it once they start in
milliseconds and share those pages (their PSS falls; their RSS, which counts shared pages, does not).

The launcher starts the server (`python -m zenfleet.fleet.forkserver FD`), which prints READY once it has
loaded everything, then asks it for each robot over a Unix socket: the robot's command-line arguments, and
the file descriptors of its stdout pipe and its log. The server forks twice: the grandchild becomes the robot
(own session and process group, as `start_new_session`), and the middle process exits at once, so the robot
is re-parented to the launcher, which made itself a child subreaper (Linux): it waits for its robots and reads
their exit status as for any child. Nothing here runs a thread or opens a Zenoh session before forking.
Linux only; elsewhere (or if the server cannot start) robots are spawned as plain processes."""

from __future__ import annotations

import ctypes
import gc
import json
import os
import select
import socket
import subprocess
import sys
import time
import traceback

PR_SET_CHILD_SUBREAPER = 36
MAX_REQUEST_BYTES = 1 << 16
REPARENT_WAIT_S = 5.0  # a robot waits this long at most for its middle process to be gone
# The server's own command line carries this much blank padding, so that each robot can write its own command
# line over it (what `ps -f` shows, as for a robot started by hand).
ARGV_PADDING = 2048


def can_fork() -> bool:
    """Whether robots can be forked here: Linux, with pidfds that work (a kernel before 5.3 or a seccomp filter
    refuses them at run time, not at import)."""
    if not (sys.platform.startswith("linux") and hasattr(socket, "send_fds") and hasattr(os, "pidfd_open")):
        return False
    try:
        os.close(os.pidfd_open(os.getpid()))
    except OSError:
        return False
    return True


class ForkedProcess:
    """A robot forked by the server, with the part of subprocess.Popen's interface the launcher uses. Its exit
    is seen through a pidfd (readable once it has exited); its status comes from waitpid, as the launcher is
    its parent after re-parenting."""

    def __init__(self, pid: int, stdout):
        self.pid = pid
        self.stdout = stdout
        self.returncode: int | None = None
        self._pidfd = os.pidfd_open(pid)

    def poll(self) -> int | None:
        if self.returncode is None:
            try:
                pid, status = os.waitpid(self.pid, os.WNOHANG)
            except ChildProcessError:  # already reaped elsewhere: its status is lost (Popen says 0 then)
                self._set(0)
                return self.returncode
            if pid != 0:
                self._set(os.waitstatus_to_exitcode(status))
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        if self.poll() is not None:
            return self.returncode
        poller = select.poll()  # (select.select refuses fds past 1024)
        poller.register(self._pidfd, select.POLLIN)
        if not poller.poll(None if timeout is None else max(0, int(timeout * 1000))):
            raise subprocess.TimeoutExpired(f"robot pid {self.pid}", timeout)
        _, status = os.waitpid(self.pid, 0)
        self._set(os.waitstatus_to_exitcode(status))
        return self.returncode

    def _set(self, code: int) -> None:
        self.returncode = code
        os.close(self._pidfd)


class NoReply(RuntimeError):
    """The fork server took a request and gave no pid back."""


class ForkServer:
    """The launcher's side: start the server, wait for its READY, fork robots through it, stop it."""

    def __init__(self, proc: subprocess.Popen, sock: socket.socket):
        self.proc = proc
        self.sock = sock
        self.ready = False

    @classmethod
    def start(cls, env: dict, log_path) -> ForkServer:
        """Start the server (loading the robot stack takes it ~1 s). This process becomes a child subreaper."""
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.prctl(PR_SET_CHILD_SUBREAPER, 1, 0, 0, 0) != 0:
            raise OSError(ctypes.get_errno(), "cannot become a child subreaper")
        ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        with open(log_path, "ab") as log:
            proc = subprocess.Popen([sys.executable, "-m", "zenfleet.fleet.forkserver", str(theirs.fileno()),
                                     " " * ARGV_PADDING],
                                    stdout=subprocess.PIPE, stderr=log, stdin=subprocess.DEVNULL, env=env,
                                    pass_fds=(theirs.fileno(),), start_new_session=True)
        theirs.close()
        return cls(proc, ours)

    def wait_ready(self, timeout_s: float) -> bool:
        """True once the server said READY; False if it exited or did not within timeout_s (then it is stopped
        and robots are spawned as plain processes)."""
        ready, _, _ = select.select([self.proc.stdout], [], [], timeout_s)
        line = self.proc.stdout.readline() if ready else b""
        self.ready = line.startswith(b"READY")
        if not self.ready:
            self.close()
        return self.ready

    def spawn(self, args: list[str], stdout_fd: int, stderr_fd: int, timeout_s: float = 10.0) -> int:
        """Fork `zenfleet <args>` with these stdout and stderr; returns its pid. ConnectionError if the server is
        gone before it took the request (nothing was forked); NoReply if it took it and did not answer (a robot
        may have been forked: not safe to start another in its place)."""
        self.sock.settimeout(timeout_s)
        try:
            socket.send_fds(self.sock, [json.dumps(args).encode()], [stdout_fd, stderr_fd])
        except OSError as exc:
            raise ConnectionError(f"the fork server is gone ({exc})") from None
        try:
            reply = json.loads(self.sock.recv(256) or b"{}")
        except (OSError, ValueError) as exc:
            raise NoReply(f"the fork server did not answer ({exc})") from None
        if "pid" not in reply:
            raise NoReply("the fork server did not answer with a pid")
        return int(reply["pid"])

    def close(self, grace_s: float = 3.0) -> None:
        """Stop the server (its robots live on): a closed socket ends its loop."""
        self.sock.close()
        try:
            self.proc.wait(grace_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        if self.proc.stdout is not None:
            self.proc.stdout.close()


# --- the server ------------------------------------------------------------------------------------------

def _show_command_line(argv: list[str]) -> None:
    """Overwrite this process's command line (/proc/self/cmdline: the argument area of its stack, inherited
    from the server) with `argv`, cut to that area's size. Linux: its bounds are fields 48-49 of
    /proc/self/stat."""
    try:
        fields = open("/proc/self/stat").read().rsplit(")", 1)[1].split()
        start, end = int(fields[45]), int(fields[46])  # fields[0] is field 3 (state)
    except (OSError, IndexError, ValueError):
        return
    data = b"\0".join(os.fsencode(a) for a in argv)[:max(0, end - start - 1)]
    if start <= 0 or end <= start:
        return
    ctypes.memmove(start, data + b"\0" * (end - start - len(data)), end - start)


def _become_robot(args: list[str], fds: list[int], sock: socket.socket, launcher: int, pid_w: int) -> None:
    """In the grandchild: the robot's own session and standard streams, then `zenfleet <args>`. Never returns.
    `pid_w` is closed once the robot leads its own session: the server (and so the launcher) hears the pid only
    then, so that signalling its process group cannot miss."""
    code = 1
    try:
        os.setsid()
        os.close(pid_w)
        null = os.open(os.devnull, os.O_RDONLY)
        os.dup2(null, 0)
        os.dup2(fds[0], 1)
        os.dup2(fds[1], 2)
        for fd in (null, *fds):
            os.close(fd)
        sock.close()
        # The middle process exits right after forking us: the launcher adopts us then. Until it has, the
        # robot's tie to its launcher (zenfleet.proc.die_with_supervisor) would see the wrong parent.
        deadline = time.monotonic() + REPARENT_WAIT_S
        while os.getppid() != launcher and time.monotonic() < deadline:
            time.sleep(0.001)
        _show_command_line([sys.executable, "-m", "zenfleet", *args])
        from zenfleet.cli import main

        code = int(main(args) or 0)
    except SystemExit as exc:  # argparse and friends, as the interpreter treats them
        if exc.code is None or isinstance(exc.code, int):
            code = exc.code or 0
        else:
            print(exc.code, file=sys.stderr)
            code = 1
    except BaseException:  # noqa: BLE001  # a forked child must never return into the server's loop
        traceback.print_exc()
    finally:
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            os._exit(code)


def serve(sock: socket.socket) -> None:
    """Fork one robot per request until the launcher closes the socket."""
    launcher = os.getppid()
    while True:
        msg, fds, _, _ = socket.recv_fds(sock, MAX_REQUEST_BYTES, 2)
        if not msg:
            return
        try:
            args = json.loads(msg)
            if len(fds) != 2 or not isinstance(args, list) or not all(isinstance(a, str) for a in args):
                raise ValueError("a request is a list of arguments and two file descriptors")
        except ValueError as exc:
            print(f"zenfleet forkserver: bad request ignored: {exc}", file=sys.stderr)
            for fd in fds:
                os.close(fd)
            sock.send(b"{}")
            continue
        sys.stdout.flush()
        sys.stderr.flush()
        pid_r, pid_w = os.pipe()
        middle = os.fork()
        if middle == 0:
            os.close(pid_r)
            robot = os.fork()
            if robot == 0:
                _become_robot(args, fds, sock, launcher, pid_w)
            os.write(pid_w, str(robot).encode())
            os._exit(0)
        os.close(pid_w)
        with os.fdopen(pid_r, "rb") as pipe:
            robot = int(pipe.read() or b"-1")
        # Reaped, the middle process has exited, so the robot already belongs to the launcher when it hears the
        # pid: its waitpid works from the first call.
        os.waitpid(middle, 0)
        for fd in fds:
            os.close(fd)
        sock.send(json.dumps({"pid": robot} if robot > 0 else {}).encode())


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    sock = socket.socket(fileno=int(argv[0]))
    from zenfleet.cli import NOT_LOADED
    from zenfleet.proc import die_with_supervisor, name_process, report_resources

    for blocked in NOT_LOADED["robot"]:  # as `zenfleet robot` does, before anything imports them
        sys.modules.setdefault(blocked, None)
    die_with_supervisor(15)
    name_process("zf-forkserver")
    import zenfleet.robot_agent.process  # noqa: F401  # everything a robot imports, imported once here
    from zenfleet.config import load_config
    from zenfleet.robot_agent.brain import warm

    warm(load_config(None))  # kernel types depend on no config value: the defaults load (or compile) them all
    gc.freeze()  # what is loaded stays as it is: robots' collections then leave these shared pages unwritten
    print("READY", flush=True)
    try:
        serve(sock)
    finally:
        report_resources("forkserver")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

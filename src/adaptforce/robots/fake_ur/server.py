"""The network side of the fake UR controller: RTDE, dashboard, script port, optional Net F/T.

One :class:`FakeURServer` binds the ports, runs the controller cycle in a thread paced to wall
time, streams RTDE data packages at each client's requested rate and answers the dashboard.
It must run in its own process: the ``ur_rtde`` clients hang when the server shares theirs.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import socket
import struct
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ...artifacts import write_json
from . import rtde_wire as wire
from .controller import FakeController

log = logging.getLogger("adaptforce.fake_ur")

# ATI Net F/T "RDT" UDP protocol: request header 0x1234, commands, 36-byte records.
RDT_REQUEST = struct.Struct(">HHI")
RDT_RECORD = struct.Struct(">III6i")
RDT_HEADER = 0x1234
RDT_STOP = 0x0000
RDT_START_REALTIME = 0x0002
RDT_SET_SOFTWARE_BIAS = 0x0042
NETFT_COUNTS_PER_FORCE = 1_000_000


@dataclass(frozen=True)
class Ports:
    """Where the fake listens. Port 0 lets the operating system choose (the ready line says)."""

    host: str = "127.0.0.1"
    rtde: int = 30004
    dashboard: int = 29999
    script: int = 30003
    netft: int | None = None  # UDP; None = no external sensor


def _recv_exact(conn: socket.socket, n: int) -> bytes:
    buf = bytearray()
    while len(buf) < n:
        chunk = conn.recv(n - len(buf))
        if not chunk:
            raise EOFError
        buf += chunk
    return bytes(buf)


class _RTDESession:
    """One RTDE client connection: its recipes and its data stream."""

    def __init__(self, server: FakeURServer, conn: socket.socket, addr: Any) -> None:
        self.server = server
        self.conn = conn
        self.addr = addr
        self.send_lock = threading.Lock()
        self.outputs: list[tuple[int, list[Any], Any, struct.Struct]] = []
        self.inputs: dict[int, tuple[list[str], list[str], struct.Struct]] = {}
        self.frequency = 0.0
        self.every = 1
        self.started = False
        self.alive = True

    def send(self, data: bytes) -> None:
        with self.send_lock:
            self.conn.sendall(data)

    def run(self) -> None:
        ctl = self.server.controller
        try:
            while self.alive:
                size, kind = wire.HEADER.unpack(_recv_exact(self.conn, wire.HEADER.size))
                body = _recv_exact(self.conn, size - wire.HEADER.size)
                if kind == wire.DATA_PACKAGE:
                    rid = body[0]
                    recipe = self.inputs.get(rid)
                    if recipe is None:
                        log.warning("RTDE %s: data for unknown input recipe %d", self.addr, rid)
                        continue
                    names, types, st = recipe
                    values = wire.unflatten(st.unpack(body[1:]), types)
                    ctl.write_inputs(dict(zip(names, values, strict=True)))
                elif kind == wire.REQUEST_PROTOCOL_VERSION:
                    (version,) = struct.unpack(">H", body[:2])
                    self.send(wire.frame(kind, bytes([1 if version in (1, 2) else 0])))
                elif kind == wire.GET_URCONTROL_VERSION:
                    self.send(wire.frame(kind, struct.pack(">IIII", *ctl.config.controller_version)))
                elif kind == wire.SETUP_OUTPUTS:
                    (freq,) = struct.unpack(">d", body[:8])
                    names = [n for n in body[8:].decode().split(",") if n]
                    types = [wire.OUTPUT_TYPES.get(n, wire.NOT_FOUND) for n in names]
                    rid = len(self.outputs) + 1
                    max_hz = 1.0 / ctl.tick_s
                    self.frequency = min(max(freq, 1.0), max_hz)
                    self.every = max(1, round(max_hz / self.frequency))
                    ok = wire.NOT_FOUND not in types
                    if ok:
                        getters = [ctl.value_getter(n, t) for n, t in zip(names, types, strict=True)]
                        self.outputs.append((rid, getters, wire.flattener(types), wire.recipe_struct(types)))
                    missing = [n for n, t in zip(names, types, strict=True) if t == wire.NOT_FOUND]
                    with ctl.lock:
                        ctl.summary.rtde_output_recipes.append(
                            {"frequency_Hz": freq, "fields": len(names), "not_found": missing})
                    log.info("RTDE %s: output recipe %d at %g Hz: %d fields, not found: %s", self.addr, rid, freq,
                             len(names), missing)
                    self.send(wire.frame(kind, bytes([rid if ok else 0]) + ",".join(types).encode()))
                elif kind == wire.SETUP_INPUTS:
                    names = [n for n in body.decode().split(",") if n]
                    types = [wire.INPUT_TYPES.get(n, wire.NOT_FOUND) for n in names]
                    ok = wire.NOT_FOUND not in types
                    rid = len(self.inputs) + 1 if ok else 0
                    if ok:
                        self.inputs[rid] = (names, types, wire.recipe_struct(types))
                    self.send(wire.frame(kind, bytes([rid]) + ",".join(types).encode()))
                elif kind == wire.START:
                    self.started = bool(self.outputs)
                    self.send(wire.frame(kind, bytes([1 if self.started else 0])))
                    log.info("RTDE %s: start (%s)", self.addr, "accepted" if self.started else "refused")
                elif kind == wire.PAUSE:
                    self.started = False
                    self.send(wire.frame(kind, b"\x01"))
                else:
                    log.warning("RTDE %s: unknown package type %d", self.addr, kind)
        except (EOFError, OSError):
            pass
        finally:
            self.close()

    def stream(self, tick: int, snapshot: dict[str, Any]) -> None:
        """Send this client's data packages if one is due at this controller cycle."""
        if not (self.started and self.alive) or tick % self.every:
            return
        for rid, getters, flatten, st in self.outputs:
            flat = flatten([g(snapshot) for g in getters])
            try:
                self.send(wire.frame(wire.DATA_PACKAGE, bytes([rid]) + st.pack(*flat)))
            except OSError:
                self.close()
                return

    def close(self) -> None:
        if self.alive:
            self.alive = False
            log.info("RTDE %s: closed", self.addr)
        try:
            self.conn.close()
        except OSError:
            pass


# Dashboard commands whose answer never depends on the controller's state.
_FIXED_REPLIES: dict[str, str] = {
    "is in remote control": "true",
    "robotmode": "Robotmode: RUNNING",
    "get loaded program": "Loaded program: <unnamed>",
    "play": "Failed to execute: play",
    "power on": "Powering on",
    "power off": "Powering off",
    "brake release": "Brake releasing",
    "close popup": "closing popup",
    "close safety popup": "closing safety popup",
    "isprogramsaved": "true <unnamed>",
}


class FakeURServer:
    """The fake controller on the network.

    Parameters
    ----------
    controller : FakeController
        The simulated controller state.
    ports : Ports
        Where to listen.
    summary_path : path, optional
        Where :meth:`close` writes what the fake saw (JSON).
    """

    def __init__(self, controller: FakeController, ports: Ports = Ports(), *, summary_path: Path | None = None) -> None:
        self.controller = controller
        self.ports_requested = ports
        self.summary_path = summary_path
        self._stop = threading.Event()
        self._sessions: list[_RTDESession] = []
        self._sessions_lock = threading.Lock()
        self._listeners: list[socket.socket] = []
        self._threads: list[threading.Thread] = []
        self._netft: socket.socket | None = None
        self._netft_peer: Any = None
        self._netft_seq = 0
        self.bound: dict[str, int] = {}

    # -- life cycle ----------------------------------------------------------------------------

    def start(self) -> dict[str, Any]:
        """Bind every port and start the threads; return the ready record (host and ports)."""
        p = self.ports_requested
        for name, port, handler in (("rtde", p.rtde, self._rtde_client), ("dashboard", p.dashboard, self._dashboard),
                                    ("script", p.script, self._script_client)):
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind((p.host, port))
            s.listen(8)
            self._listeners.append(s)
            self.bound[name] = s.getsockname()[1]
            self._spawn(self._accept_loop, s, handler, name=f"fake-ur-{name}")
        if p.netft is not None:
            u = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            u.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            u.bind((p.host, p.netft))
            self._netft = u
            self.bound["netft"] = u.getsockname()[1]
            self._spawn(self._netft_loop, name="fake-ur-netft")
        self._spawn(self._cycle_loop, name="fake-ur-cycle")
        return {"event": "ready", "host": p.host, **{f"{k}_port": v for k, v in self.bound.items()}}

    def _spawn(self, target: Any, *args: Any, name: str) -> None:
        t = threading.Thread(target=target, args=args, name=name, daemon=True)
        t.start()
        self._threads.append(t)

    def request_stop(self) -> None:
        """Ask :meth:`wait` to return (safe from a signal handler)."""
        self._stop.set()

    def wait(self) -> None:
        """Block until :meth:`close` is called (from a signal handler or another thread)."""
        while not self._stop.wait(0.2):
            pass

    def close(self) -> None:
        """Stop serving, close every socket and write the summary."""
        self._stop.set()
        for s in self._listeners:
            try:
                s.close()
            except OSError:
                pass
        with self._sessions_lock:
            for sess in self._sessions:
                sess.close()
        if self._netft is not None:
            self._netft.close()
        if self.summary_path is not None:
            with self.controller.lock:
                summary = dataclasses.asdict(self.controller.summary)
            write_json(self.summary_path, {"schema_version": 1, **summary})

    # -- the controller cycle ----------------------------------------------------------------------

    def _cycle_loop(self) -> None:
        ctl = self.controller
        T = ctl.tick_s
        t_next = time.monotonic()
        while not self._stop.is_set():
            ctl.tick()
            snapshot = ctl.outputs()
            with self._sessions_lock:
                sessions = [s for s in self._sessions if s.alive]
                self._sessions = sessions
            for sess in sessions:
                sess.stream(ctl.ticks, snapshot)
            self._netft_send()
            while ctl.messages:
                log.warning("%s", ctl.messages.popleft())
            t_next += T
            delay = t_next - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            elif delay < -0.1:
                # Far behind (this process was starved on a busy machine): the simulated world
                # pauses rather than bursting through 50 cycles. Shorter delays are caught up
                # cycle by cycle, so controller time keeps up with wall time. Counted.
                ctl.summary.overruns += 1
                t_next = time.monotonic()

    # -- RTDE ----------------------------------------------------------------------------------------

    def _accept_loop(self, listener: socket.socket, handler: Any) -> None:
        while not self._stop.is_set():
            try:
                conn, addr = listener.accept()
            except OSError:
                return
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            threading.Thread(target=handler, args=(conn, addr), daemon=True).start()

    def _rtde_client(self, conn: socket.socket, addr: Any) -> None:
        sess = _RTDESession(self, conn, addr)
        with self._sessions_lock:
            self._sessions.append(sess)
        log.info("RTDE %s: connected", addr)
        sess.run()

    # -- dashboard -----------------------------------------------------------------------------------

    def dashboard_reply(self, command: str) -> tuple[str, bool]:
        """The dashboard server's answer to one command line, and whether to hang up."""
        ctl = self.controller
        cfg = ctl.config
        cmd = command.strip()
        low = cmd.lower()
        ctl.record_dashboard(cmd)
        with ctl.lock:
            running = ctl.program_running
            pstop = ctl.protective_stopped
        if low in _FIXED_REPLIES:
            return _FIXED_REPLIES[low], False
        if low == "polyscopeversion":
            return cfg.polyscope_version, False
        if low == "get serial number":
            return cfg.serial_number, False
        if low == "get robot model":
            return cfg.robot_model, False
        if low == "running":
            return f"Program running: {'true' if running else 'false'}", False
        if low == "safetystatus":
            return f"Safetystatus: {'PROTECTIVE_STOP' if pstop else 'NORMAL'}", False
        if low == "safetymode":
            return f"Safetymode: {'PROTECTIVE_STOP' if pstop else 'NORMAL'}", False
        if low == "programstate":
            return ("PLAYING rtde_control" if running else "STOPPED <unnamed>"), False
        if low == "stop":
            ctl.stop_program()
            return "Stopped", False
        if low == "pause":
            ctl.stop_program()
            return "Pausing program", False
        if low == "unlock protective stop":
            ctl.unlock_protective_stop()
            return "Protective stop releasing", False
        if low.startswith("popup "):
            return "showing popup", False
        if low == "quit":
            return "Disconnected", True
        if low == "shutdown":
            return "Shutting down", True
        return f"could not understand: '{cmd}'", False

    def _dashboard(self, conn: socket.socket, addr: Any) -> None:
        try:
            conn.sendall(b"Connected: Universal Robots Dashboard Server\n")
            with conn.makefile("rb") as f:
                for raw in f:
                    reply, hang_up = self.dashboard_reply(raw.decode(errors="replace"))
                    log.info("dashboard %s: %r -> %r", addr, raw.strip(), reply)
                    conn.sendall((reply + "\n").encode())
                    if hang_up:
                        break
        except OSError:
            pass
        finally:
            conn.close()

    # -- script port ---------------------------------------------------------------------------------

    def _script_client(self, conn: socket.socket, addr: Any) -> None:
        """Collect programs: a program is complete at its top-level ``end`` (or after a pause)."""
        buf = ""
        conn.settimeout(0.3)
        try:
            while not self._stop.is_set():
                try:
                    chunk = conn.recv(65536)
                except TimeoutError:
                    if buf.strip():
                        self._run_program(buf)
                        buf = ""
                    continue
                if not chunk:
                    break
                buf += chunk.decode(errors="replace")
                while True:
                    cut = _program_end(buf)
                    if cut is None:
                        break
                    self._run_program(buf[:cut])
                    buf = buf[cut:]
        except OSError:
            pass
        finally:
            if buf.strip():
                self._run_program(buf)
            conn.close()

    def _run_program(self, text: str) -> None:
        first = text.strip().splitlines()[0] if text.strip() else ""
        log.info("script port: program %r (%d bytes)", first, len(text))
        if first.startswith(("def ", "sec ")):
            self.controller.run_script(text)

    # -- Net F/T (external sensor) -------------------------------------------------------------------

    def _netft_loop(self) -> None:
        assert self._netft is not None
        while not self._stop.is_set():
            try:
                data, peer = self._netft.recvfrom(64)
            except OSError:
                return
            if len(data) < RDT_REQUEST.size:
                continue
            header, command, _count = RDT_REQUEST.unpack(data[: RDT_REQUEST.size])
            if header != RDT_HEADER:
                continue
            if command == RDT_START_REALTIME:
                self._netft_peer = peer
            elif command == RDT_STOP:
                self._netft_peer = None
            elif command == RDT_SET_SOFTWARE_BIAS:
                with self.controller.lock:
                    self.controller.ext_sensor.zero()

    def _netft_send(self) -> None:
        peer = self._netft_peer
        if peer is None or self._netft is None:
            return
        self._netft_seq += 1
        # The sensor's z axis points along the probe into the tissue; the tissue pushes back.
        fz = -self.controller.external_force()
        rec = RDT_RECORD.pack(self._netft_seq, self._netft_seq, 0, 0, 0, round(fz * NETFT_COUNTS_PER_FORCE), 0, 0, 0)
        try:
            self._netft.sendto(rec, peer)
        except OSError:
            self._netft_peer = None


def _program_end(text: str) -> int | None:
    """Index just past the top-level ``end`` line that closes the first program in ``text``."""
    pos = 0
    started = False
    for line in text.splitlines(keepends=True):
        if not line.endswith("\n"):
            return None  # incomplete last line
        stripped = line.rstrip("\r\n")
        if stripped.startswith(("def ", "sec ")):
            started = True
        elif started and stripped == "end":
            return pos + len(line)
        pos += len(line)
    return None


def print_ready(record: dict[str, Any]) -> None:
    """The one line on stdout that tells a parent process the fake is listening."""
    sys.stdout.write(json.dumps(record) + "\n")
    sys.stdout.flush()

"""External force sensors on the probe: the :class:`ForceSensor` protocol and ATI Net F/T.

A backend whose arm has no usable force reading (or a better one on the probe) reads this
instead; the UR backend uses it with ``force_source = "external"``, configured in
``[backend.external_sensor]`` (:class:`ExternalSensorConfig`).
"""

from __future__ import annotations

import math
import socket
import struct
import threading
import time
from dataclasses import dataclass
from typing import Any, Literal, Protocol, runtime_checkable

import numpy as np

from ..config import param
from ..errors import InputError, RobotError
from .urmath import unit


@dataclass(frozen=True)
class ExternalSensorConfig:
    """An external force sensor along the probe (``[backend.external_sensor]``)."""

    kind: Literal["netft"] = param("netft", doc="sensor driver: 'netft' = ATI Net F/T (RDT over UDP)")
    host: str = param("192.168.1.1", doc="sensor address")
    port: int = param(49152, doc="RDT UDP port", ge=1, le=65535)
    counts_per_force: float = param(1_000_000.0, doc="counts per newton (the sensor's calibration)", gt=0.0)
    axis_sensor: tuple[float, ...] = param((0.0, 0.0, 1.0), doc="probe axis in the sensor frame (into the tissue)")
    force_sign: float = param(-1.0, doc="+1 or -1: compressive force = sign · (F · axis_sensor)")
    stale_after_s: float = param(0.05, doc="a reading older than this is NaN", gt=0.0, le=5.0)
    tare_samples: int = param(50, doc="samples averaged by tare()", ge=1, le=10_000)

    def __post_init__(self) -> None:
        if self.force_sign not in (-1.0, 1.0):
            raise InputError(f"external_sensor force_sign must be 1 or -1, got {self.force_sign!r}")
        if len(self.axis_sensor) != 3:
            raise InputError(f"external_sensor axis_sensor must have 3 elements, got {list(self.axis_sensor)}")





@runtime_checkable
class ForceSensor(Protocol):
    """A force sensor on the probe, read along the probe axis.

    ``read`` returns the compressive force [N] (> 0 when the probe pushes on the tissue), or
    NaN when the sensor has no fresh sample (the safety layer then retracts). ``tare`` zeroes
    it (call it out of contact). ``close`` releases it.
    """

    def read(self) -> float: ...

    def tare(self) -> None: ...

    def close(self) -> None: ...


class NetFTSensor:
    """ATI Net F/T (and compatible) sensor over its RDT UDP protocol: an example ForceSensor.

    It asks the sensor to stream, keeps the newest record in a background thread, and
    projects the force on ``axis_sensor``: ``force_N = force_sign · (F · axis) / counts_per_force``.
    ``tare`` sends the sensor's software-bias command and waits for ``tare_samples`` samples.
    """

    REQUEST = struct.Struct(">HHI")
    RECORD = struct.Struct(">III6i")

    def __init__(self, config: ExternalSensorConfig, *, clock: Any = time.monotonic) -> None:
        self.config = config
        self._axis = unit(config.axis_sensor, what="external_sensor axis_sensor")
        self._clock = clock
        self._lock = threading.Lock()
        self._latest: tuple[float, float] | None = None  # (local time, projected force)
        self._count = 0
        self._stop = threading.Event()
        self._addr = (config.host, config.port)
        try:
            self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self._sock.settimeout(0.1)
            self._sock.connect(self._addr)
            self._send(0x0002, 0)  # start real-time streaming, unlimited samples
        except OSError as exc:
            raise RobotError(f"external force sensor at {config.host}:{config.port}: {exc}") from None
        self._thread = threading.Thread(target=self._receive, name="netft", daemon=True)
        self._thread.start()

    def _send(self, command: int, count: int = 0) -> None:
        self._sock.send(self.REQUEST.pack(0x1234, command, count))

    def _receive(self) -> None:
        cpf = self.config.counts_per_force
        while not self._stop.is_set():
            try:
                data = self._sock.recv(64)
            except TimeoutError:
                continue
            except OSError:
                if self._stop.is_set():
                    return
                time.sleep(0.01)  # e.g. ICMP port unreachable while the sensor boots
                continue
            if len(data) < self.RECORD.size:
                continue
            rec = self.RECORD.unpack(data[: self.RECORD.size])
            f = np.asarray(rec[3:6], dtype=float) / cpf
            value = self.config.force_sign * float(np.dot(f, self._axis))
            with self._lock:
                self._latest = (self._clock(), value)
                self._count += 1

    def read(self) -> float:
        with self._lock:
            latest = self._latest
        if latest is None or self._clock() - latest[0] > self.config.stale_after_s:
            return math.nan
        return latest[1]

    def tare(self) -> None:
        self._send(0x0042)
        with self._lock:
            start = self._count
        deadline = self._clock() + 2.0
        while self._clock() < deadline:
            with self._lock:
                if self._count - start >= self.config.tare_samples:
                    return
            time.sleep(0.002)
        raise RobotError(f"external force sensor at {self._addr[0]}:{self._addr[1]}: no data while taring")

    def close(self) -> None:
        self._stop.set()
        try:
            self._send(0x0000)
        except OSError:
            pass
        self._sock.close()
        self._thread.join(timeout=1.0)


def make_force_sensor(config: ExternalSensorConfig) -> ForceSensor:
    """The built-in external sensor named by ``config.kind``."""
    if config.kind == "netft":
        return NetFTSensor(config)
    raise InputError(f"unknown external_sensor kind {config.kind!r}")  # pragma: no cover (Literal-checked)

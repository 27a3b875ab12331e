"""Live telemetry, receiving side: datagrams of ``telemicro_runtime/c/tm_telemetry.c``.

The loop sends chosen columns of its cycle record every ``decimation``-th cycle to a local UDP
port (``[runtime] telemetry_port``); :class:`TelemetryReceiver` binds that port (loopback by
default), checks every datagram (size, magic, version, type, crc32), keeps the latest window of
each signal and computes the status shown by ``telemicro-runtime watch``: cycle rate, latency,
flywheel speeds and the safe state.  Layout: ``tm_telemetry.h`` and docs/rig_protocol.md.
"""
from __future__ import annotations

import collections
import math
import select
import socket
import struct
import time
import zlib
from dataclasses import dataclass, field

from telemicro_contract.errors import InputError

__all__ = ["TelemetryError", "DATA_SIZE", "TEXT_SIZE", "decode", "encode_data", "TelemetryReceiver"]

DATA_SIZE = 172
TEXT_SIZE = 556
MAX_SIGNALS = 16
_DATA, _SCHEMA, _EVENT = 1, 2, 3
_HEAD = struct.Struct("<4sBBHQQdII")   # magic version type n seq cycle time flags reserved (40 bytes)


class TelemetryError(InputError):
    """A datagram that is not a valid telemetry packet (the message says which check failed)."""


def decode(buf: bytes) -> dict:
    """Check and decode one datagram.

    Parameters
    ----------
    buf : bytes
        One datagram.

    Returns
    -------
    dict
        ``{"type": "data"|"schema"|"event", "seq", "cycle", "time", "safe", "n"}`` plus
        ``values`` (data), ``names`` and ``sample_time`` (schema) or ``text`` (event).

    Raises
    ------
    TelemetryError
        Wrong size, magic, version, type, signal count or crc32.
    """
    if len(buf) not in (DATA_SIZE, TEXT_SIZE):
        raise TelemetryError(f"telemetry datagram of {len(buf)} bytes: expected {DATA_SIZE} or {TEXT_SIZE}")
    magic, version, type_, n, seq, cycle, t, flags, _ = _HEAD.unpack_from(buf)
    if magic != b"TMTL":
        raise TelemetryError(f"bad magic {magic!r}: not a telemicro telemetry datagram")
    if version != 1:
        raise TelemetryError(f"telemetry version {version}: this viewer reads version 1")
    want = DATA_SIZE if type_ == _DATA else TEXT_SIZE
    if type_ not in (_DATA, _SCHEMA, _EVENT) or len(buf) != want:
        raise TelemetryError(f"telemetry type {type_} with {len(buf)} bytes")
    if not 1 <= n <= MAX_SIGNALS:
        raise TelemetryError(f"telemetry with {n} signals: expected 1..{MAX_SIGNALS}")
    (crc,) = struct.unpack_from("<I", buf, len(buf) - 4)
    if crc != zlib.crc32(buf[:-4]):
        raise TelemetryError("telemetry datagram with a bad crc32")
    out = {"seq": seq, "cycle": cycle, "time": t, "safe": bool(flags & 1), "n": n}
    if type_ == _DATA:
        out.update(type="data", values=list(struct.unpack_from(f"<{n}d", buf, 40)))
    else:
        text = buf[40:552].split(b"\0\0", 1)[0]
        if type_ == _SCHEMA:
            names = [s.decode("ascii", "replace") for s in text.split(b"\0") if s]
            out.update(type="schema", names=names[:n], sample_time=t)
        else:
            out.update(type="event", text=buf[40:552].split(b"\0", 1)[0].decode("utf-8", "replace"))
    return out


def encode_data(values, *, seq: int, cycle: int, time_s: float, safe: bool = False) -> bytes:
    """A data datagram as the C side writes it (for tests and tools).

    Parameters
    ----------
    values : sequence of float
        Signal values (at most 16).
    seq : int
        Datagram sequence number.
    cycle : int
        Loop cycle.
    time_s : float
        Controller time [s].
    safe : bool, optional
        Safe state latched.
    """
    vals = list(values) + [0.0] * (MAX_SIGNALS - len(values))
    body = _HEAD.pack(b"TMTL", 1, _DATA, len(values), seq, cycle, time_s, int(safe), 0) + struct.pack("<16d", *vals)
    return body + struct.pack("<I", zlib.crc32(body))


@dataclass
class _Rate:
    samples: collections.deque = field(default_factory=lambda: collections.deque(maxlen=50))

    def add(self, wall: float, cycle: int) -> None:
        self.samples.append((wall, cycle))

    def value(self) -> float:
        if len(self.samples) < 2:
            return math.nan
        (w0, c0), (w1, c1) = self.samples[0], self.samples[-1]
        return (c1 - c0) / (w1 - w0) if w1 > w0 else math.nan


class TelemetryReceiver:
    """Binds the telemetry port and keeps the last ``window`` seconds of every signal.

    Parameters
    ----------
    port : int
        UDP port (0: any free port, see :attr:`port`).
    host : str
        Local address to bind (loopback by default).
    window : float
        Seconds of history kept per signal (in the loop's clock).
    """

    def __init__(self, port: int = 0, host: str = "127.0.0.1", window: float = 5.0):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        try:
            self.sock.bind((host, port))
        except OSError as exc:
            self.sock.close()
            raise TelemetryError(f"cannot listen for telemetry on {host}:{port}: {exc}") from None
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.window = window
        self.names: list[str] = []
        self.sample_time = math.nan
        self.time: collections.deque = collections.deque()
        self.series: dict[str, collections.deque] = {}
        self.latest: dict[str, float] = {}
        self.cycle = -1
        self.safe = False
        self.event = ""
        self.received = 0
        self.rejected = 0
        self.lost = 0
        self._last_seq = None
        self._rate = _Rate()

    def close(self) -> None:
        self.sock.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def _take(self, msg: dict, wall: float) -> None:
        if self._last_seq is not None and msg["seq"] > self._last_seq + 1:
            self.lost += msg["seq"] - self._last_seq - 1
        self._last_seq = msg["seq"] if self._last_seq is None else max(self._last_seq, msg["seq"])
        if msg["type"] == "schema":
            if msg["names"] != self.names:
                self.names = msg["names"]
                self.series = {n: collections.deque() for n in self.names}
                self.time.clear()
            self.sample_time = msg["sample_time"]
            return
        if msg["type"] == "event":
            self.safe, self.event = True, msg["text"]
            return
        self.safe = self.safe or msg["safe"]
        self.cycle = msg["cycle"]
        self._rate.add(wall, msg["cycle"])
        if not self.names:
            return  # values without a schema yet: wait for it (sent every 100 datagrams)
        self.time.append(msg["time"])
        for name, v in zip(self.names, msg["values"]):
            self.series[name].append(v)
            self.latest[name] = v
        while self.time and self.time[-1] - self.time[0] > self.window:
            self.time.popleft()
            for d in self.series.values():
                d.popleft()

    def poll(self, timeout: float = 0.0, max_datagrams: int = 100000) -> int:
        """Receive what has arrived (waiting up to ``timeout`` s for the first); returns the count.

        Parameters
        ----------
        timeout : float, optional
            Seconds to wait for the first datagram [s].
        max_datagrams : int, optional
            Datagrams read at most.
        """
        n = 0
        end = time.monotonic() + timeout
        while n < max_datagrams:
            try:
                buf = self.sock.recv(4096)
            except BlockingIOError:
                left = end - time.monotonic()
                if left <= 0 or not select.select([self.sock], [], [], left)[0]:
                    break
                continue
            try:
                msg = decode(buf)
            except TelemetryError:
                self.rejected += 1
                continue
            self.received += 1
            n += 1
            self._take(msg, time.monotonic())
        return n

    def cycle_rate(self) -> float:
        """Loop cycles per wall-clock second, over the last 50 data datagrams [Hz]."""
        return self._rate.value()

    def status(self) -> dict:
        """``{"cycle", "time", "cycle_rate_hz", "latency_us", "compute_us", "flywheels", "safe", "event", ...}``."""
        fly = {n.replace("state_xf_", ""): v for n, v in self.latest.items() if n.startswith("state_xf_")}
        return {"cycle": self.cycle, "time": self.time[-1] if self.time else math.nan,
                "cycle_rate_hz": self.cycle_rate(), "latency_us": self.latest.get("latency_us", math.nan),
                "compute_us": self.latest.get("compute_us", math.nan), "flywheels": fly, "safe": self.safe,
                "event": self.event, "received": self.received, "rejected": self.rejected, "lost": self.lost}

    def status_line(self) -> str:
        """One line: time, cycle, rate, latency, flywheel speeds, safe state."""
        s = self.status()
        if s["cycle"] < 0:
            return f"waiting for telemetry on 127.0.0.1:{self.port} ..."
        rate = s["cycle_rate_hz"]
        fly = " ".join(f"{k} {v:.3g}" for k, v in s["flywheels"].items()) or "-"
        safe = f"LATCHED ({s['event']})" if s["safe"] and s["event"] else ("LATCHED" if s["safe"] else "no")
        return (f"t {s['time']:.3f} s  cycle {s['cycle']}  rate {rate / 1e3:.2f} kHz  "
                f"latency {s['latency_us']:.1f} us  compute {s['compute_us']:.1f} us  flywheels {fly}  "
                f"safe state: {safe}  (rx {s['received']}, lost {s['lost']}, bad {s['rejected']})")

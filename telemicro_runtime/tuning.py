"""Safe online tuning, Python side: ``telemicro-runtime tune DESIGN.toml --set Kp=... --port P``.

What the paper's DAQ software offered (changing gains while the rig runs), made safe:

1. the candidate design is the running design with the new ``[controller]`` (or flywheel)
   values, validated like any design file;
2. it must pass **every** check of ``telemicro-design check``
   (:func:`telemicro_design.passivity.check_design`) -- otherwise nothing is sent and
   :class:`TuningRejected` names the failing checks;
3. and lie inside the admissible box of every parameter (:func:`admissible_box`: the box the
   gate computed at generation, compiled into the loop);
4. only then is the full controller parameter vector of the candidate
   (:func:`telemicro_design.controller.controller_parameters`) signed with the shared key of
   the design (``[runtime] tuning_key_file``, HMAC-SHA256) for the running loop's session, its
   design (``design_sha256``, which must be the loop's) and a fresh sequence number, and sent to
   the loop's tuning port (loopback by default);
5. the loop (``telemicro_runtime/c/tm_tuning.c``) verifies format, signature, session, design,
   sequence and box, and at the cycle boundary it would apply the vector, that the change adds
   no energy to the controller at its current state (flywheels, virtual springs:
   ``controller_storage``); it swaps the vector in atomically, records each changed entry
   (cycle, name, old, new) and answers with the cycle, or the reason it was refused (the
   running gains then stay untouched).

Where the guarantee lives: the C side cannot run the passivity checks, so it trusts the
signature; "applied only if it passes every check" therefore holds as long as the key is only
used by this gate.  Anyone holding the key can sign any vector: keep the key file readable by
the rig's operators only.  The C side independently refuses malformed, unsigned, replayed,
other-session and non-finite updates.

HMAC is computed with Python's :mod:`hmac` (OpenSSL-backed) and checked on the C side with
OpenSSL's libcrypto.  Packet layout: ``telemicro_runtime/c/tm_tuning.h``, docs/rig_protocol.md.
"""
from __future__ import annotations

import argparse
import hashlib
import hmac
import json
import math
import socket
import struct
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from telemicro_contract.errors import SolverError
from telemicro_contract.packets import TUNE_STATUS, TUNE_TYPES, TUNING

__all__ = ["TuningError", "TuningRejected", "PACKET_SIZE", "MAX_ENTRIES", "BOX_LADDER", "load_key",
           "tunable_parameters", "admissible_box", "candidate_design",
           "encode_update", "encode_session_request", "decode_reply", "TuningClient", "tune", "main"]

PACKET_SIZE = TUNING.size
MAX_ENTRIES = TUNING.max_entries
_MAC_OFF = TUNING.mac_offset
_MAGIC = TUNING.magic
_UPDATE, _REPLY, _SESSION = TUNE_TYPES["update"], TUNE_TYPES["reply"], TUNE_TYPES["session"]
#: Reply status codes (tm_tune_reason of the generated tm_contract.h).
STATUS = tuple(text for _, text in TUNE_STATUS)
#: Flywheel keys an update may change, besides every ``[controller]`` key.
FLYWHEEL_TUNABLE = ("M_f", "f_o")


class TuningError(SolverError):
    """The update could not be delivered, or the loop refused it (the message says why)."""


class TuningRejected(TuningError):
    """The candidate design fails the deployment gate; nothing was sent.

    Attributes
    ----------
    failed : list of str
        The failing checks (``"id (parameters)"``).
    message : str
        Why, with the failing checks.
    failed : sequence of str
        The failing checks.
    """

    def __init__(self, message: str, failed: Sequence[str]):
        super().__init__(message)
        self.failed = list(failed)


def load_key(design) -> bytes:
    """The shared tuning key of ``design`` (``[runtime] tuning_key_file``, hex digits).

    Parameters
    ----------
    design : telemicro_design.design.Design
        The design.

    Raises
    ------
    TuningError
        If the design names no key file, the file is missing, or it holds fewer than 16 bytes.
    """
    name = design.runtime.get("tuning_key_file", "")
    if not name:
        raise TuningError(f"{design.name}: [runtime] tuning_key_file is not set: create a key with "
                          "`openssl rand -hex 32 > tuning.key` and set tuning_key_file = \"tuning.key\"")
    path = Path(name)
    if not path.is_absolute() and design.path is not None:
        path = design.path.parent / path
    try:
        mode = path.stat().st_mode & 0o777
        text = "".join(path.read_text().split())
        key = bytes.fromhex(text)
    except FileNotFoundError:
        raise TuningError(f"{design.name}: [runtime] tuning_key_file {path} does not exist") from None
    except ValueError:
        raise TuningError(f"{path}: expected hex digits (e.g. `openssl rand -hex 32 > {path.name}`)") from None
    if mode & 0o077:
        raise TuningError(f"{path} is readable or writable by others (mode {mode:04o}): anyone who can read it can "
                          f"sign updates; chmod 600 {path}")
    if len(key) < TUNING.min_key:
        raise TuningError(f"{path}: the key has {len(key)} bytes; use at least {TUNING.min_key} (`openssl rand -hex 32`)")
    return key


#: Factors tried when widening a parameter's online-tuning box, outwards from the design's value.
BOX_LADDER = (1.05, 1.1, 1.25, 1.5, 2.0, 3.0, 5.0, 10.0)


def tunable_parameters(design) -> dict[str, tuple[str, str]]:
    """The entries of the controller's ``par`` an online update may change, with where they live
    in the design: ``{"Kp": ("controller", "Kp"), "M_f_L1": ("L1", "M_f"), ...}`` (every
    ``[controller]`` key, and ``M_f``, ``f_o`` of each flywheel).  Every other entry (sample time,
    believed plant values, voltage limits, filters, switches) is fixed at its design value.

    Parameters
    ----------
    design : telemicro_design.design.Design
        The design.
    """
    from telemicro_design.controller import parameter_names
    from telemicro_design.design import CONTROLLER_KEYS, FLYWHEELS

    out = {k: ("controller", k) for k in CONTROLLER_KEYS}
    out.update({f"{k}_{n}": (n, k) for n in FLYWHEELS for k in FLYWHEEL_TUNABLE})
    assert set(out) <= set(parameter_names(design.structure))
    return out


def _with(design, values: Mapping[str, float]):
    """``design`` with tunable parameters replaced (no re-validation: the box search only scales
    values the design file validated by positive factors)."""
    import dataclasses

    where = tunable_parameters(design)
    ctrl, fly = dict(design.controller), {n: dict(f) for n, f in design.flywheels.items()}
    for name, v in values.items():
        sec, key = where[name]
        (ctrl if sec == "controller" else fly[sec])[key] = float(v)
    return dataclasses.replace(design, controller=ctrl, flywheels=fly)


def _margins(design) -> np.ndarray:
    from telemicro_design.passivity import run_checks

    return np.array([c.margin for believed in (False, True) for c in run_checks(design, believed)])


def _passes(design) -> bool:
    from telemicro_design.passivity import run_checks

    return all(c.passed for believed in (False, True) for c in run_checks(design, believed))


def _passes_alone(design, par) -> bool:
    """The paper's checks and the sampled loop's stability at Ts (what one parameter's widening
    needs); ``par`` is the design's parameter vector."""
    from telemicro_design.sampled_loop import check_sampled_stability

    return _passes(design) and check_sampled_stability(design, par).passed


def _groups(design, names: Sequence[str]) -> list[list[str]]:
    """Tunables that share a check (a margin moves when either moves), as connected groups."""
    base = _margins(design)
    touches = {}
    for n in names:
        v = _value(design, n)
        moved = _margins(_with(design, {n: v * 1.05})) if v != 0 else base
        touches[n] = set(np.flatnonzero(~np.isclose(moved, base, rtol=1e-12, atol=0.0)))
    groups: list[tuple[set, list]] = []
    for n in names:
        merged = [g for g in groups if g[0] & touches[n]]
        for g in merged:
            groups.remove(g)
        checks = set(touches[n]).union(*(g[0] for g in merged))
        groups.append((checks, [m for g in merged for m in g[1]] + [n]))
    return [g[1] for g in groups]


def _value(design, name: str) -> float:
    sec, key = tunable_parameters(design)[name]
    return float(design.controller[key] if sec == "controller" else design.flywheels[sec][key])


_BOXES: dict = {}


def admissible_box(design) -> tuple[np.ndarray, np.ndarray]:
    """The box of ``par`` inside which an online update keeps the design admissible: every check
    of the paper (:func:`telemicro_design.passivity.run_checks`, identified and believed) holds at
    every vertex of the box, and the sampled loop is stable at Ts along each parameter's range.

    Each tunable (:func:`tunable_parameters`) is widened alone along :data:`BOX_LADDER` (up to
    10x and 1/10x of its design value) while the paper's checks and the sampled loop's spectral
    radius (:func:`telemicro_design.sampled_loop.check_sampled_stability`) hold at each step;
    then, for each group of tunables that share a paper check, those checks are evaluated at
    every vertex of the group's box, and the group's factors are narrowed one ladder step at a
    time until all vertices pass.  The paper's checks are inequalities monotone in each tunable
    (the decay rate of (25) is checked at the vertices too), so a box whose vertices pass
    passes inside; the spectral radius and the saturation of the nominal scenario are not
    checked at the vertices (every parameter's own range only, and the saturation not at all:
    it needs a 15 s simulation per point).  A parameter whose design value is 0 keeps the box
    {0}; the entries that are not tunable keep their design value ([v, v]).  The loop enforces
    the box (``tm_tuning.c``); the tuner still runs the whole gate, saturation included, on each
    candidate before it signs.

    Parameters
    ----------
    design : telemicro_design.design.Design
        The design (one search per design and process).

    Returns
    -------
    (numpy.ndarray, numpy.ndarray)
        Lower and upper bounds over ``parameter_names(design.structure)`` (``PARAMETER_NAMES`` for
        the paper's slave).
    """
    from telemicro_design.design import design_to_dict

    fingerprint = json.dumps(design_to_dict(design), sort_keys=True, default=str)
    if fingerprint in _BOXES:  # the same design in one process (generate, then each tune): one search
        return tuple(b.copy() for b in _BOXES[fingerprint])
    _BOXES[fingerprint] = box = _admissible_box(design)
    return tuple(b.copy() for b in box)


def _admissible_box(design) -> tuple[np.ndarray, np.ndarray]:
    import itertools

    from telemicro_design.controller import controller_parameters, parameter_names

    par = np.asarray(controller_parameters(design), float)
    lo, hi = par.copy(), par.copy()
    names = [n for n in tunable_parameters(design) if _value(design, n) != 0]
    if not _passes(design):
        return lo, hi  # a forced build: nothing is tunable
    index = {n: i for i, n in enumerate(parameter_names(design.structure))}

    def alone(n, value):
        p = par.copy()
        p[index[n]] = value
        return _passes_alone(_with(design, {n: value}), p)

    step = {}
    for n in names:
        v = _value(design, n)
        up = down = 0
        for i, f in enumerate(BOX_LADDER):
            if not alone(n, v * f):
                break
            up = i + 1
        for i, f in enumerate(BOX_LADDER):
            if not alone(n, v / f):
                break
            down = i + 1
        step[n] = [down, up]

    def bounds(n):
        v, (d, u) = _value(design, n), step[n]
        return (v / BOX_LADDER[d - 1] if d else v, v * BOX_LADDER[u - 1] if u else v)

    for group in _groups(design, names):
        while True:
            corners = itertools.product(*[bounds(n) for n in group])
            if all(_passes(_with(design, dict(zip(group, c)))) for c in corners):
                break
            for n in group:  # narrow the whole group one ladder step
                step[n] = [max(0, step[n][0] - 1), max(0, step[n][1] - 1)]
            if all(s == [0, 0] for s in (step[n] for n in group)):
                break
    for n in names:
        lo[index[n]], hi[index[n]] = bounds(n)
    return lo, hi


def candidate_design(design, changes: Mapping[str, float]):
    """The running design with new gains, validated as a design file is.

    Parameters
    ----------
    design : telemicro_design.design.Design
    changes : mapping
        ``{"Kp": 2e5, "Kv": 900, "L1.f_o": 1e-3, ...}``: any ``[controller]`` key, or
        ``FLYWHEEL.M_f`` / ``FLYWHEEL.f_o``.

    Raises
    ------
    TuningError
        For a key that cannot be tuned online (the message lists the ones that can).
    """
    from telemicro_design.design import CONTROLLER_KEYS, FLYWHEELS, DesignError

    ctrl, fly = {}, {}
    for key, value in changes.items():
        if key in CONTROLLER_KEYS:
            ctrl[key] = value
        elif "." in key and key.split(".", 1)[0] in FLYWHEELS and key.split(".", 1)[1] in FLYWHEEL_TUNABLE:
            name, sub = key.split(".", 1)
            fly.setdefault(name, {})[sub] = value
        else:
            raise TuningError(f"{key!r} cannot be tuned online: use a [controller] key ({', '.join(CONTROLLER_KEYS)}) "
                              f"or FLYWHEEL.M_f / FLYWHEEL.f_o with FLYWHEEL in {', '.join(FLYWHEELS)}")
    kw = {}
    if ctrl:
        kw["controller"] = ctrl
    if fly:
        kw["flywheels"] = fly
    try:
        return design.replace(**kw)
    except DesignError as exc:
        raise TuningError(f"the candidate design is not valid: {exc}") from None


def _mac(key: bytes, body: bytes) -> bytes:
    return hmac.new(key, body[:_MAC_OFF], hashlib.sha256).digest()


def encode_update(par: Sequence[float], *, session: int, seq: int, key: bytes, design_sha256: bytes = b"",
                  indices: Sequence[int] | None = None) -> bytes:
    """A signed update packet carrying ``par`` (all of it, or the entries at ``indices``).

    Parameters
    ----------
    par : sequence of float
        The parameter vector (or the values at ``indices``).
    session : int
        The running loop's session id.
    seq : int
        Sequence number (above the last accepted).
    key : bytes
        The shared key.
    design_sha256 : bytes, optional
        sha256 of the candidate design file.
    indices : sequence of int, optional
        Indices of the entries (default all).

    Raises
    ------
    TuningError
        With more than :data:`MAX_ENTRIES` entries or a value that is not finite.
    """
    idx = list(range(len(par))) if indices is None else list(indices)
    vals = [float(par[i]) for i in range(len(par))] if indices is None else [float(v) for v in par]
    if not 1 <= len(idx) <= MAX_ENTRIES or len(idx) != len(vals):
        raise TuningError(f"an update carries 1..{MAX_ENTRIES} entries, got {len(idx)}")
    bad = [i for i, v in zip(idx, vals) if not math.isfinite(v)]
    if bad:
        raise TuningError(f"par[{bad[0]}] is not finite: refusing to sign it")
    b = bytearray(PACKET_SIZE)
    b[0:4] = _MAGIC
    struct.pack_into("<BBHQQQ", b, 4, TUNING.version, _UPDATE, len(idx), seq, 0, session)
    b[TUNING.sha_offset:TUNING.sha_offset + 32] = (design_sha256 + bytes(32))[:32]
    for k, (i, v) in enumerate(zip(idx, vals)):
        struct.pack_into("<IId", b, TUNING.entries_offset + TUNING.entry_size * k, i, 0, v)
    b[_MAC_OFF:] = _mac(key, bytes(b))
    return bytes(b)


def encode_session_request() -> bytes:
    """The (unsigned) request for the running loop's session id."""
    return _MAGIC + bytes([TUNING.version, _SESSION]) + bytes(PACKET_SIZE - 6)


def decode_reply(buf: bytes, key: bytes) -> dict:
    """Verify and decode the loop's reply.

    Parameters
    ----------
    buf : bytes
        The datagram.
    key : bytes
        The shared key.

    Returns
    -------
    dict
        ``{"status": int, "reason": str, "seq", "cycle", "session", "text"}``.

    Raises
    ------
    TuningError
        If it is not a correctly signed reply.
    """
    if len(buf) != PACKET_SIZE or buf[:4] != _MAGIC or buf[4] != TUNING.version or buf[5] != _REPLY:
        raise TuningError(f"not a tuning reply ({len(buf)} bytes)")
    if not hmac.compare_digest(_mac(key, buf), buf[_MAC_OFF:]):
        raise TuningError("the reply's signature does not verify: the loop uses another key")
    status, seq, cycle, session = struct.unpack_from("<HQQQ", buf, 6)
    text = buf[TUNING.entries_offset:_MAC_OFF].split(b"\0", 1)[0].decode("utf-8", "replace")
    return {"status": status, "reason": STATUS[status] if status < len(STATUS) else f"status {status}",
            "seq": seq, "cycle": cycle, "session": session, "design_sha256": buf[32:64].hex(), "text": text}


class TuningClient:
    """Talks to one running loop's tuning port.

    Parameters
    ----------
    port : int
        The loop's tuning port.
    key : bytes
        The shared key.
    host : str
        The loop's address (loopback by default).
    timeout : float
        Seconds to wait for each reply [s].
    """

    def __init__(self, port: int, key: bytes, host: str = "127.0.0.1", timeout: float = 2.0):
        self.addr = (host, int(port))
        self.key = key
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.settimeout(timeout)
        self._session: int | None = None
        #: design_sha256 of the design the loop runs (from its answer to the session request)
        self.loop_design: str | None = None

    def close(self) -> None:
        self.sock.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def _exchange(self, pkt: bytes, want_seq: int | None) -> dict:
        self.sock.sendto(pkt, self.addr)
        deadline = time.monotonic() + (self.sock.gettimeout() or 2.0)
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TuningError(f"no reply from the loop at {self.addr[0]}:{self.addr[1]}: is it running with "
                                  "a tuning port, and with this design's key?")
            self.sock.settimeout(left)
            try:
                buf, _ = self.sock.recvfrom(2048)
            except socket.timeout:
                continue
            try:
                rep = decode_reply(buf, self.key)
            except TuningError:
                continue  # not for us
            if want_seq is None or rep["seq"] == want_seq:
                return rep

    def session(self) -> int:
        """The running loop's session id (asked once, then cached)."""
        if self._session is None:
            rep = self._exchange(encode_session_request(), None)
            self._session, self.loop_design = rep["session"], rep["design_sha256"]
        return self._session

    def send(self, par: Sequence[float], design_sha256: bytes = b"", seq: int | None = None,
             indices: Sequence[int] | None = None) -> dict:
        """Sign and send a full parameter vector; returns the loop's reply (see :func:`decode_reply`).

        ``seq`` defaults to the wall clock in ns, which increases across tuner restarts.

        Parameters
        ----------
        par : sequence of float
            The full parameter vector.
        design_sha256 : bytes, optional
            sha256 of the candidate design file.
        seq : int, optional
            Sequence number (default the wall clock in ns).
        indices : sequence of int, optional
            Send only these entries of ``par`` (the loop keeps the others).
        """
        seq = time.time_ns() if seq is None else int(seq)
        if indices is not None:
            indices = list(indices)
            par = [par[i] for i in indices]
        pkt = encode_update(par, session=self.session(), seq=seq, key=self.key, design_sha256=design_sha256,
                            indices=indices)
        return self._exchange(pkt, seq)


@dataclass
class TuneResult:
    """What :func:`tune` did: the gate's verdict and the loop's answer."""

    changes: dict
    checks: int
    applied_cycle: int
    reply: dict

    def to_dict(self) -> dict:
        return {"changes": self.changes, "checks_passed": self.checks, "applied_cycle": self.applied_cycle,
                "reply": self.reply}


def tune(design_path: str | Path, changes: Mapping[str, float], *, port: int | None = None,
         host: str = "127.0.0.1", timeout: float = 2.0) -> TuneResult:
    """Gate, sign and send a gain update to the loop running ``design_path``.

    Parameters
    ----------
    design_path : str or Path
        The design the loop was generated from (its ``[runtime]`` names the key file and, by
        default, the port).
    changes : mapping
        New values (see :func:`candidate_design`).
    port : int, optional
        The loop's tuning port (default ``[runtime] tuning_port``).
    host : str
        The loop's address.
    timeout : float
        Seconds to wait for each reply [s].

    Returns
    -------
    TuneResult

    Raises
    ------
    TuningRejected
        The candidate fails a check; nothing was sent.
    TuningError
        Bad key/port/changes, no reply, or the loop refused the update (reason in the message).
    """
    from telemicro_design.controller import controller_parameters, parameter_names
    from telemicro_design.design import load_design
    from telemicro_design.passivity import check_design

    from .seal import design_digest

    design = load_design(design_path)
    cand = candidate_design(design, changes)
    key = load_key(design)
    port = port if port is not None else design.runtime.get("tuning_port", 0)
    if isinstance(port, bool) or not isinstance(port, int) or not 1 <= port <= 65535:
        raise TuningError(f"{design_path}: tuning port {port!r}: pass --port P or set [runtime] tuning_port to a port "
                          "in 1..65535")
    with TuningClient(port, key, host, timeout) as client:
        client.session()  # which design the loop runs: the one the update is computed from, or nothing is sent
        mine = {design_digest(design, forced)[0]: forced for forced in (False, True)}
        if client.loop_design not in mine:
            raise TuningError(f"the loop at {host}:{port} runs design {client.loop_design[:16]}..., not {design_path} "
                              f"({next(iter(mine))[:16]}...): tune with the design the loop was generated from; "
                              "nothing was sent")
        report = check_design(cand, suggest=False)
        if not report.passed:
            failed = [f"{c.id} ({c.parameters})" for c in report.failed()]
            raise TuningRejected(f"the update {dict(changes)} fails the deployment gate (checks {', '.join(failed)}); "
                                 "nothing was sent and the running gains are unchanged", failed)
        lo, hi = admissible_box(design)
        par = [float(v) for v in controller_parameters(cand)]
        for i, (v, a, b) in enumerate(zip(par, lo, hi)):
            if not a <= v <= b:
                name = parameter_names(design.structure)[i]
                raise TuningRejected(f"{name} = {v:.9g} is outside its admissible box [{a:.9g}, {b:.9g}] (every vertex "
                                     "of it passes the gate; the loop enforces it): nothing was sent", [f"box ({name})"])
        # every other entry is fixed at its design value (its box is a point): the tunables suffice, and
        # a family member's longer vector (56 for N = 3 + quadratic + 2 creep) exceeds one packet
        names = parameter_names(design.structure)
        tunable = sorted(names.index(n) for n in tunable_parameters(design))
        rep = client.send(par, bytes.fromhex(client.loop_design),
                          indices=None if len(par) <= MAX_ENTRIES else tunable)
    if rep["status"] != 0:
        raise TuningError(f"the loop refused the update: {rep['text']}")
    return TuneResult(dict(changes), len(report.checks), int(rep["cycle"]), rep)


def main(argv: Sequence[str] | None = None) -> int:
    """``telemicro-runtime tune DESIGN.toml --set KEY=VALUE... [--port P] [--host H] [--json]``.

    Exit 0 applied, 1 refused (by the gate or by the loop) or not delivered, 2 bad input.

    Parameters
    ----------
    argv : sequence of str, optional
        Command-line arguments.
    """
    from .rigconfig import port_number

    ap = argparse.ArgumentParser(prog="telemicro-runtime tune",
                                 description="Gate, sign and send a gain update to the running loop.")
    ap.add_argument("design")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", required=True)
    ap.add_argument("--port", type=port_number)
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--timeout", type=float, default=2.0)
    ap.add_argument("--json", action="store_true")
    ns = ap.parse_args(argv)
    from .run import parse_settings

    try:
        changes = parse_settings(ns.set)
    except ValueError as exc:
        print(f"telemicro-runtime tune: {exc}", file=sys.stderr)
        return 2
    try:
        res = tune(ns.design, changes, port=ns.port, host=ns.host, timeout=ns.timeout)
    except TuningRejected as exc:
        print(f"telemicro-runtime tune: {exc}", file=sys.stderr)
        return 1
    except TuningError as exc:
        print(f"telemicro-runtime tune: {exc}", file=sys.stderr)
        return 1
    except ValueError as exc:  # DesignError
        print(f"telemicro-runtime tune: {exc}", file=sys.stderr)
        return 2
    if ns.json:
        print(json.dumps(res.to_dict(), indent=2))
    else:
        print(f"[tune] applied {res.changes} at cycle {res.applied_cycle}: {res.reply['text']}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

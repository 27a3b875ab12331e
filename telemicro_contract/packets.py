"""The online-tuning packet (telemicro_runtime.tuning <-> telemicro_runtime/c/tm_tuning.c).

Layout (:data:`TUNING`, little-endian, docs/rig_protocol.md "Online tuning")::

     0   4 magic "TMTU"      4 1 version      5 1 type (1 update, 2 reply, 3 session request)
     6   2 n entries (update) / status (reply)
     8   8 seq               16 8 cycle (reply: cycle the update was applied at, else 0)
    24   8 session id (the loop's random id of this run; 0 in a session request)
    32  32 sha256 of the candidate design file
    64 768 entries: max_entries x {u32 index, u32 reserved = 0, f64 value}; reply: NUL-terminated text
   832  32 HMAC-SHA256(key, bytes 0..831)  (a session request carries zeros here)

:data:`TUNE_STATUS` are the reply status codes (and the loop's reject counters), in order.
The C constants come from the generated header ``tm_contract.h``.
"""
from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType
from typing import Mapping

__all__ = ["PacketLayout", "TUNING", "TUNE_TYPES", "TUNE_STATUS"]


@dataclass(frozen=True)
class PacketLayout:
    """Sizes and offsets of the tuning packet [bytes].

    Parameters
    ----------
    magic : bytes
        First four bytes.
    version : int
        Protocol version (byte 4).
    size : int
        Whole packet.
    sha_offset : int
        Start of the design's sha256 (32 bytes).
    entries_offset : int
        Start of the entries.
    entry_size : int
        One entry (u32 index, u32 reserved, f64 value).
    max_entries : int
        Entries per packet.
    mac_offset : int
        Start of the HMAC-SHA256 (32 bytes, the end of the packet).
    min_key : int
        Shortest key accepted.
    """

    magic: bytes
    version: int
    size: int
    sha_offset: int
    entries_offset: int
    entry_size: int
    max_entries: int
    mac_offset: int
    min_key: int

    def __post_init__(self) -> None:
        if (len(self.magic) != 4 or self.sha_offset + 32 > self.entries_offset
                or self.entries_offset + self.entry_size * self.max_entries != self.mac_offset
                or self.mac_offset + 32 != self.size):
            raise ValueError(f"inconsistent packet layout {self!r}")


TUNING = PacketLayout(magic=b"TMTU", version=1, size=864, sha_offset=32, entries_offset=64, entry_size=16,
                      max_entries=48, mac_offset=832, min_key=16)

#: Packet types (byte 5).
TUNE_TYPES: Mapping[str, int] = MappingProxyType({"update": 1, "reply": 2, "session": 3})

#: Reply status / reject reasons, in code order: (C name suffix, text).
TUNE_STATUS = (
    ("OK", "accepted"),
    ("SHORT", "short"),
    ("LONG", "oversized"),
    ("MAGIC", "bad magic"),
    ("BAD_VERSION", "wrong version"),
    ("TYPE", "wrong type"),
    ("BAD_N", "bad entry count"),
    ("RESERVED", "reserved not zero"),
    ("MAC", "bad signature"),
    ("SESSION_ID", "wrong session"),
    ("REPLAY", "replayed"),
    ("INDEX", "bad index"),
    ("NONFINITE", "not finite"),
    ("BOX", "outside box"),
    ("BUSY", "loop busy"),
    ("DESIGN", "other design"),   # computed from another design than the running one (design_sha256)
    ("ENERGY", "adds energy"),    # would add energy to the controller at the loop's current state
)

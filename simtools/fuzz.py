"""Fuzzed MAVLink bytes: random noise, well-formed messages of random content, and
mutations of well-formed messages, from a seeded generator (repeatable).

What a link may see from a noisy radio, a confused ground station or a hostile
peer. Every well-formed message is addressed to a system other than the one
under test (``avoid_system``) and never broadcast (target 0): a real autopilot
obeys a valid command from anyone, so a fuzzer that sent "disarm" to system 1
would test the protocol, not robustness. A mutated message reaches system 1
only if a flipped byte lands on the target and the 16-bit checksum still
matches, which with the default seed never happens (the tests count what the
target accepted).
"""

from __future__ import annotations

import math
import random
import struct
from collections.abc import Iterator
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

_INT_RANGES = {
    "int8_t": (-(2**7), 2**7 - 1),
    "uint8_t": (0, 2**8 - 1),
    "int16_t": (-(2**15), 2**15 - 1),
    "uint16_t": (0, 2**16 - 1),
    "int32_t": (-(2**31), 2**31 - 1),
    "uint32_t": (0, 2**32 - 1),
    "int64_t": (-(2**63), 2**63 - 1),
    "uint64_t": (0, 2**64 - 1),
}
_FLOATS = (math.nan, math.inf, -math.inf, 0.0, -0.0, 1e38, -1e38, 1e-38)


def _float(rng: random.Random, double: bool) -> float:
    if rng.random() < 0.2:
        return rng.choice(_FLOATS)
    value: float = rng.uniform(-1e4, 1e4) * 10.0 ** rng.randint(-6, 6)
    # Through float32 where the wire carries float32, so that pack() never overflows.
    if double:
        return value
    return float(struct.unpack("<f", struct.pack("<f", max(-3e38, min(3e38, value))))[0])


def _value(rng: random.Random, kind: str) -> Any:
    if kind in ("float", "double"):
        return _float(rng, kind == "double")
    if kind == "char":
        return bytes(rng.randrange(256) for _ in range(rng.randrange(0, 20)))
    low, high = _INT_RANGES[kind]
    return rng.choice((low, high, 0, rng.randint(low, high)))


def random_message(rng: random.Random, avoid_system: int = 1) -> Any:
    """A well-formed message of a random type with random field values, never for
    ``avoid_system`` nor broadcast."""
    cls = rng.choice(list(mavlink.mavlink_map.values()))
    args: list[Any] = []
    for name, kind, length in zip(cls.fieldnames, cls.fieldtypes, cls.array_lengths, strict=True):
        if name == "target_system":
            args.append(rng.choice([s for s in (2, 42, 200, 255) if s != avoid_system]))
        elif length and kind != "char":
            args.append([_value(rng, kind) for _ in range(length)])
        elif kind == "char":
            args.append(_value(rng, kind)[: length or 1])
        else:
            args.append(_value(rng, kind))
    return cls(*args)


def _pack(rng: random.Random, mav: Any, avoid_system: int) -> bytes:
    for _ in range(20):  # a few message classes refuse some random values: draw again
        try:
            return bytes(random_message(rng, avoid_system).pack(mav))
        except (struct.error, ValueError, TypeError, OverflowError):
            continue
    return b""


def _mutate(rng: random.Random, frame: bytes) -> bytes:
    data = bytearray(frame)
    how = rng.randrange(5)
    if how == 0 and data:  # bit flips
        for _ in range(rng.randint(1, 4)):
            data[rng.randrange(len(data))] ^= 1 << rng.randrange(8)
    elif how == 1 and len(data) > 2:  # cut short
        del data[rng.randrange(1, len(data)) :]
    elif how == 2 and len(data) > 1:  # a wrong length byte
        data[1] = rng.randrange(256)
    elif how == 3:  # a frame start inside the payload, then the rest
        data[rng.randrange(len(data) or 1) : 0] = b"\xfd"
    else:  # two frames spliced
        data += data[rng.randrange(len(data) or 1) :]
    return bytes(data)


def fuzz_chunks(seed: int, total_bytes: int, avoid_system: int = 1) -> Iterator[bytes]:
    """Chunks (each a datagram, or a write on a stream) adding up to ``total_bytes``:
    a third noise, a third well-formed random messages, a third mutated ones."""
    rng = random.Random(seed)
    mav = mavlink.MAVLink(None, srcSystem=rng.randint(2, 250), srcComponent=190)
    sent = 0
    while sent < total_bytes:
        kind = rng.randrange(3)
        if kind == 0:
            chunk = rng.randbytes(rng.randint(1, 300))
        elif kind == 1:
            chunk = _pack(rng, mav, avoid_system)
        else:
            chunk = _mutate(rng, _pack(rng, mav, avoid_system))
        chunk = chunk[: total_bytes - sent] or b"\x00"
        sent += len(chunk)
        yield chunk

"""The UDP relay between the companion and the mock vehicle, over real sockets, with a
companion that is a process of its own (so that this one can hold its own lock)."""

from __future__ import annotations

import itertools
import re
import socket
import subprocess
import sys
import textwrap
import time
from collections.abc import Iterator

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from simtools.demo import free_port
from simtools.relays import UdpRelay

# A companion (udpin) that binds its port (and says so), waits for the vehicle's first
# datagram through the relay,
# then sends a SET_POSITION_TARGET_LOCAL_NED every 50 ms back to where it came from.
SENDER = textwrap.dedent(
    """
    import socket, sys, time
    from pymavlink.dialects.v20 import ardupilotmega as mavlink
    port, count = int(sys.argv[1]), int(sys.argv[2])
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", port))
    s.settimeout(10.0)
    print("ready", flush=True)
    _, relay = s.recvfrom(2048)
    mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    print("go", flush=True)
    t = time.monotonic()
    for i in range(count):
        msg = mavlink.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, 8, 0b0000_0101_1100_0111, 0, 0, 0, float(i), 0, 0, 0, 0, 0, 0, 0.1)
        s.sendto(msg.pack(mav), relay)
        t += 0.05
        time.sleep(max(0.0, t - time.monotonic()))
    """
)


@pytest.fixture
def vehicle() -> Iterator[socket.socket]:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(5.0)
    yield s
    s.close()


def heartbeat() -> bytes:
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    return bytes(mavlink.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3).pack(mav))


def start_sender(companion_port: int, count: int) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-c", SENDER, str(companion_port), str(count)],
        stdout=subprocess.PIPE,
        text=True,
    )


def connect(vehicle: socket.socket, relay: UdpRelay, count: int) -> subprocess.Popen[str]:
    """Start the sender, then let the vehicle's first datagram reach it through the relay."""
    sender = start_sender(relay.companion_port, count)
    assert sender.stdout is not None and sender.stdout.readline().strip() == "ready"
    vehicle.sendto(heartbeat(), ("127.0.0.1", relay.vehicle_port))
    assert sender.stdout.readline().strip() == "go"
    return sender


def test_setpoints_are_forwarded_noted_and_cut(vehicle: socket.socket) -> None:
    with UdpRelay(free_port(), free_port()) as relay:
        sender = connect(vehicle, relay, 40)
        parser = mavlink.MAVLink(None)
        arrived = [parser.parse_buffer(vehicle.recvfrom(2048)[0]) for _ in range(10)]
        assert [(m[0].get_msgId(), m[0].vx) for m in arrived] == [(84, i) for i in range(10)]
        relay.cut(0.6)
        cut_at = time.monotonic()
        assert sender.wait(10.0) == 0
        seen = list(relay.setpoints)
    assert [s.vx_m_s for s in seen][:10] == [float(i) for i in range(10)]
    # 40 sent over 2 s; the 0.6 s cut drops about 12 of them, none noted inside it.
    assert 20 <= len(seen) <= 32, len(seen)
    assert not [s for s in seen if cut_at + 0.05 < s.time_s < cut_at + 0.55]
    assert any(s.time_s > cut_at + 0.65 for s in seen)
    # Stamped on this process's monotonic clock, in order.
    assert all(a.time_s <= b.time_s for a, b in itertools.pairwise(seen))
    assert seen[-1].time_s <= time.monotonic()


def test_a_relay_that_cannot_read_in_time_still_notes_when_each_setpoint_arrived(
    vehicle: socket.socket,
) -> None:
    """The relay is a thread of this process. While this process holds its interpreter
    lock (a regular expression that never lets go of it), the relay reads nothing; the
    kernel's receive stamps still give the sender's 50 ms spacing, not the hold (a
    relay that stamped at read time noted a 414 ms gap here)."""
    with UdpRelay(free_port(), free_port()) as relay:
        sender = connect(vehicle, relay, 30)
        time.sleep(0.2)
        t0 = time.monotonic()
        for n in range(18, 40):  # a catastrophic backtrack holds the lock in C
            re.match(r"(a+)+$", "a" * n + "b")
            if time.monotonic() - t0 > 0.4:
                break
        held_s = time.monotonic() - t0
        assert sender.wait(10.0) == 0
        time.sleep(0.2)
        seen = list(relay.setpoints)
    assert held_s > 0.4
    gaps = [b.time_s - a.time_s for a, b in itertools.pairwise(seen)]
    assert len(seen) == 30 and max(gaps) < 0.1, (len(seen), max(gaps))
    during = [s for s in seen if t0 < s.time_s < t0 + held_s]
    assert len(during) >= 5, len(during)


def attitude() -> bytes:
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    return bytes(mavlink.MAVLink_attitude_message(0, 0, 0, 0, 0, 0, 0).pack(mav))


def test_drop_holds_back_only_the_named_messages_for_its_duration(
    vehicle: socket.socket,
) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as companion:
        companion.bind(("127.0.0.1", 0))
        companion.settimeout(0.5)
        with UdpRelay(free_port(), companion.getsockname()[1]) as relay:
            relay.drop(frozenset({0}), 0.6)  # HEARTBEAT, for 0.6 s
            for _ in range(3):
                vehicle.sendto(heartbeat(), ("127.0.0.1", relay.vehicle_port))
                vehicle.sendto(attitude(), ("127.0.0.1", relay.vehicle_port))
            during = [companion.recv(512) for _ in range(3)]
            time.sleep(0.7)
            vehicle.sendto(heartbeat(), ("127.0.0.1", relay.vehicle_port))
            after = companion.recv(512)
    assert during == [attitude()] * 3  # the heartbeats were held back, the rest passed
    assert after == heartbeat()

"""A million fuzzed MAVLink bytes into the mock while it flies: no crash, no hang,
and the flight in progress goes on as commanded (issue 19, fuzzing).

The bytes (``simtools.fuzz``: noise, well-formed messages of random content
addressed elsewhere, and their mutations) arrive on a second TCP client of the
pilot's own port and as datagrams on a UDP link, paced over the 10 s in which
the pilot flies 1 m/s north in GUIDED.
"""

from __future__ import annotations

import socket
import threading
import time

import pytest

from simtools.fuzz import fuzz_chunks
from sitl_mock import Flavour, LinkSpec, VehicleConfig, VehicleThread
from sitl_mock.testing import QUICK_READY_S
from tests.sitl_mock.pilot import Pilot, custom, m, take_off

pytestmark = [pytest.mark.integration, pytest.mark.slow]

TOTAL_BYTES = 1_000_000
FLY_S = 10.0


def _blast(tcp_port: int, udp_port: int, seed: int, stop: threading.Event, sent: list[int]) -> None:
    """Half the bytes on TCP, half on UDP, spread evenly over ``FLY_S``."""
    tcp = socket.create_connection(("127.0.0.1", tcp_port))
    udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    start = time.monotonic()
    total = 0
    try:
        for k, chunk in enumerate(fuzz_chunks(seed, TOTAL_BYTES)):
            if stop.is_set():
                return
            if k % 2:
                tcp.sendall(chunk)
            else:
                udp.sendto(chunk, ("127.0.0.1", udp_port))
            total += len(chunk)
            ahead_s = start + FLY_S * total / TOTAL_BYTES - time.monotonic()
            if ahead_s > 0:
                stop.wait(ahead_s)
    finally:
        sent.append(total)
        tcp.close()
        udp.close()


def test_the_mock_flies_on_through_a_million_fuzzed_bytes() -> None:
    config = VehicleConfig(
        flavour=Flavour.ARDUPILOT,
        links=(LinkSpec("tcpin", "127.0.0.1", 0), LinkSpec("udpin", "127.0.0.1", 0)),
        estimator_ready_s=QUICK_READY_S,
    )
    with VehicleThread(config) as thread:
        tcp_port, udp_port = thread.vehicle.bound_ports
        assert tcp_port is not None and udp_port is not None
        pilot = Pilot(f"tcp:127.0.0.1:{tcp_port}")
        try:
            pilot.ask_for_streams()
            take_off(pilot, "ardupilot", 10.0)
            assert pilot.command(m.MAV_CMD_DO_SET_MODE, 1, 4, 0) == m.MAV_RESULT_ACCEPTED
            n0, e0, d0 = pilot.seen.north_m, pilot.seen.east_m, pilot.seen.down_m
            beats_before = len(pilot.received("HEARTBEAT"))

            stop, sent = threading.Event(), []
            fuzzer = threading.Thread(
                target=_blast, args=(tcp_port, udp_port, 0, stop, sent), name="fuzzer"
            )
            fuzzer.start()
            try:
                pilot.stream(FLY_S, lambda: pilot.velocity(1.0, 0.0, 0.0))
            finally:
                fuzzer.join(FLY_S)
                stop.set()
                fuzzer.join()
            pilot.stream(2.0, lambda: pilot.velocity(0.0, 0.0, 0.0))

            assert sent == [TOTAL_BYTES], f"the fuzzer sent {sent} bytes"
            # The flight went on as commanded: 1 m/s north for 10 s (the mock's own
            # acceleration limits take a little of it), nothing east, height held.
            assert 8.5 < pilot.seen.north_m - n0 < 11.0
            assert abs(pilot.seen.east_m - e0) < 0.5
            assert abs(pilot.seen.down_m - d0) < 0.5
            assert pilot.seen.armed
            assert pilot.seen.custom_mode == custom("ardupilot", "GUIDED")
            # Heartbeats kept coming at 1 Hz (13 s flown since), and commands are answered.
            assert len(pilot.received("HEARTBEAT")) - beats_before >= 10
            assert pilot.command(m.MAV_CMD_REQUEST_MESSAGE, 1) == m.MAV_RESULT_ACCEPTED
        finally:
            pilot.close()
    # Leaving VehicleThread raised HandlerCrashed had any message handler raised.

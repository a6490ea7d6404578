"""Unit tests of the mock's parts that need no socket."""

import math
import struct

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from sitl_mock.dynamics import VehicleState
from sitl_mock.faults import FaultPlan, TimeWindow, close_windows
from sitl_mock.links import LinkSpec
from sitl_mock.modes import Behaviour, Flavour, decode_do_set_mode, mode_by_name, px4_custom_mode
from sitl_mock.params import ParamStore, parse_stream_rate_param, specs_for
from sitl_mock.services import decode_setpoint


@pytest.mark.parametrize(
    ("url", "expected"),
    [
        ("udpout:127.0.0.1:14540", LinkSpec("udpout", "127.0.0.1", 14540)),
        ("udpout://127.0.0.1:14540", LinkSpec("udpout", "127.0.0.1", 14540)),
        ("tcpin:0.0.0.0:5760", LinkSpec("tcpin", "0.0.0.0", 5760)),
        ("tcp:127.0.0.1:5761", LinkSpec("tcpout", "127.0.0.1", 5761)),
        ("udpin:0.0.0.0:0", LinkSpec("udpin", "0.0.0.0", 0)),
    ],
)
def test_link_urls_parse(url, expected):
    assert LinkSpec.parse(url) == expected


@pytest.mark.parametrize(
    "url", ["serial:/dev/ttyS0", "udpout:host", "bogus:1.2.3.4:5", "udpout:127.0.0.1:0"]
)
def test_bad_link_urls_are_refused(url):
    with pytest.raises(ValueError, match="link"):
        LinkSpec.parse(url)


def test_px4_custom_mode_packing_matches_mavsdk_decoding():
    offboard = px4_custom_mode(6)
    assert (offboard >> 16) & 0xFF == 6 and (offboard >> 24) & 0xFF == 0
    hold = mode_by_name(Flavour.PX4, "AUTO.LOITER")
    assert (hold.custom_mode >> 16) & 0xFF == 4 and (hold.custom_mode >> 24) & 0xFF == 3
    assert decode_do_set_mode(Flavour.PX4, 6, 0).behaviour is Behaviour.OFFBOARD
    assert decode_do_set_mode(Flavour.PX4, 4, 3).behaviour is Behaviour.HOLD
    assert decode_do_set_mode(Flavour.PX4, 99, 0) is None


def test_ardupilot_mode_numbers():
    expected = {"STABILIZE": 0, "GUIDED": 4, "LOITER": 5, "RTL": 6, "LAND": 9, "BRAKE": 17}
    for name, number in expected.items():
        assert mode_by_name(Flavour.ARDUPILOT, name).custom_mode == number
    assert decode_do_set_mode(Flavour.ARDUPILOT, 4, 0).name == "GUIDED"


def test_px4_int_params_are_sent_bytewise_ardupilot_cast():
    px4 = ParamStore(Flavour.PX4)
    i = px4.index_of("COM_OBL_RC_ACT")
    px4.set("COM_OBL_RC_ACT", 4)
    wire = px4.encode(i)
    assert struct.unpack("<i", struct.pack("<f", wire))[0] == 4
    assert px4.decode(i, wire) == 4
    ap = ParamStore(Flavour.ARDUPILOT)
    j = ap.index_of("FS_GCS_ENABLE")
    ap.set("FS_GCS_ENABLE", 2)
    assert ap.encode(j) == 2.0


def test_param_store_refuses_unknown_and_nan():
    store = ParamStore(Flavour.PX4)
    with pytest.raises(KeyError, match="GUID_TIMEOUT"):
        store.set("GUID_TIMEOUT", 1.0)
    with pytest.raises(ValueError, match="COM_OF_LOSS_T"):
        store.set("COM_OF_LOSS_T", math.nan)


def test_fault_windows():
    w = TimeWindow.parse("5:2")
    assert w.contains(5.0) and w.contains(6.9) and not w.contains(7.0)
    assert TimeWindow.parse("3:").end_s == math.inf
    closed = close_windows((TimeWindow(1.0),), 4.0)
    assert closed == (TimeWindow(1.0, 4.0),)
    with pytest.raises(ValueError, match="packet_loss"):
        FaultPlan(packet_loss=1.5)
    with pytest.raises(ValueError, match="both refused and ignored"):
        FaultPlan(refused_commands=frozenset({400}), ignored_commands=frozenset({400}))
    assert FaultPlan(silenced_messages=(32, 30, 32)).silenced_messages == (30, 32)
    assert FaultPlan(silenced_messages=(32,)).silenced(32)
    assert not FaultPlan(silenced_messages=(32,)).silenced(33)
    with pytest.raises(ValueError, match="silenced_messages"):
        FaultPlan(silenced_messages=(-1,))


def test_ardupilot_has_stream_rate_params_per_link_all_zero():
    names = [spec.name for spec in specs_for(Flavour.ARDUPILOT, links=2)]
    for group in ("EXT_STAT", "POSITION", "EXTRA1", "EXTRA2", "EXTRA3", "RAW_SENS"):
        assert f"SR0_{group}" in names and f"SR1_{group}" in names
    assert "SR2_POSITION" not in names
    store = ParamStore(Flavour.ARDUPILOT, {"SR1_EXTRA1": 4}, links=2)
    assert store.get("SR0_EXTRA1") == 0 and store.get("SR1_EXTRA1") == 4
    assert parse_stream_rate_param("SR12_EXT_STAT") == (12, "EXT_STAT")
    assert parse_stream_rate_param("SR0_BOGUS") is None
    assert parse_stream_rate_param("GUID_TIMEOUT") is None
    assert not [n for n in (s.name for s in specs_for(Flavour.PX4, links=3)) if n.startswith("SR")]


def test_run_flags_reach_the_config():
    from sitl_mock.cli import build_parser, config_from_args

    run = ["run", "--flavour", "ardupilot", "--link", "tcpin:127.0.0.1:0"]
    flags = ["--silence", "32", "--silence", "attitude", "--estimator-ready-s", "1.5"]
    args = build_parser().parse_args([*run, *flags])
    config = config_from_args(args)
    assert config.faults.silenced_messages == (30, 32)
    assert config.estimator_ready_s == 1.5
    default = config_from_args(
        build_parser().parse_args(["run", "--flavour", "ardupilot", "--link", "tcpin:0.0.0.0:0"])
    )
    assert default.estimator_ready_s is None  # the flavour's own: a real EKF's 35 s
    with pytest.raises(SystemExit):
        build_parser().parse_args(["run", "--link", "tcpin:0.0.0.0:0", "--silence", "NOPE"])


class _Msg:
    def __init__(
        self, frame, mask, x=0.0, y=0.0, z=0.0, vx=0.0, vy=0.0, vz=0.0, yaw=0.0, yaw_rate=0.0
    ):
        self.coordinate_frame, self.type_mask = frame, mask
        self.x, self.y, self.z, self.vx, self.vy, self.vz = x, y, z, vx, vy, vz
        self.yaw, self.yaw_rate = yaw, yaw_rate


def test_setpoint_frames_follow_the_spec():
    facing_east = VehicleState(position_ned_m=(10, 0, -5), yaw_rad=math.pi / 2, on_ground=False)
    # MAVSDK set_velocity_body: BODY_NED, 0x05C7 -> body velocity, yaw rate used.
    sp = decode_setpoint(
        _Msg(mavlink.MAV_FRAME_BODY_NED, 0x05C7, vx=2.0, yaw_rate=0.5), 1.0, facing_east
    )
    assert sp is not None and sp.position_ned_m is None
    assert np.allclose(sp.velocity_ned_m_s, (0.0, 2.0, 0.0), atol=1e-9)
    assert sp.yaw_rad is None and sp.yawspeed_rad_s == 0.5
    # MAVSDK set_velocity_ned: LOCAL_NED, 0x09C7 -> NED velocity, yaw used.
    sp = decode_setpoint(
        _Msg(mavlink.MAV_FRAME_LOCAL_NED, 0x09C7, vx=1.0, yaw=0.3), 1.0, facing_east
    )
    assert np.allclose(sp.velocity_ned_m_s, (1.0, 0.0, 0.0)) and sp.yaw_rad == 0.3
    assert sp.yawspeed_rad_s is None
    # Position-only in BODY_OFFSET_NED: 1 m forward of a vehicle facing east.
    sp = decode_setpoint(_Msg(mavlink.MAV_FRAME_BODY_OFFSET_NED, 0x0DF8, x=1.0), 1.0, facing_east)
    assert np.allclose(sp.position_ned_m, (10.0, 1.0, -5.0), atol=1e-9)
    assert sp.velocity_ned_m_s is None
    assert decode_setpoint(_Msg(mavlink.MAV_FRAME_GLOBAL, 0x0DF8), 1.0, facing_east) is None

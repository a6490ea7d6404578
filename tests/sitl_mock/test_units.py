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
from sitl_mock.params import ParamStore
from sitl_mock.vehicle import decode_setpoint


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


def test_velocity_only_setpoints_hold_the_heading_yaw_commands_release_it():
    from pymavlink.dialects.v20 import common as mavlink

    from sitl_mock import LinkSpec, VehicleConfig
    from sitl_mock.modes import Behaviour, mode_for
    from sitl_mock.vehicle import MockVehicle

    v = MockVehicle(VehicleConfig(links=(LinkSpec("udpin", "127.0.0.1", 0),)))
    v.armed = True
    v.mode = mode_for(Flavour.PX4, Behaviour.OFFBOARD)
    v.truth = VehicleState(position_ned_m=(0, 0, -10), yaw_rad=1.0, on_ground=False)
    velocity_only = _Msg(mavlink.MAV_FRAME_LOCAL_NED, 0x0DC7, vx=1.0)
    v._on_set_position_target_local_ned(None, velocity_only)
    assert v._control().yawspeed_rad_s == pytest.approx(0.0)
    v.truth = VehicleState(position_ned_m=(0, 0, -10), yaw_rad=1.2, on_ground=False)  # pushed
    v._on_set_position_target_local_ned(None, velocity_only)
    assert v._control().yawspeed_rad_s < -0.1, "turns back to the held heading"
    v._on_set_position_target_local_ned(
        None, _Msg(mavlink.MAV_FRAME_BODY_NED, 0x05C7, yaw_rate=0.0)
    )
    v._control()
    v._on_set_position_target_local_ned(None, velocity_only)
    assert v._control().yawspeed_rad_s == pytest.approx(0.0), "holds the heading it has now"

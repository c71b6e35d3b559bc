"""CANSimple codec against the vendor DBC."""

from __future__ import annotations

import importlib.resources
import struct

import can
import pytest

from hilo.canbus import cansimple as cs


def test_dbc_found_through_importlib_resources():
    res = importlib.resources.files("hilo_proto").joinpath(cs.DBC_NAME)
    assert res.is_file()
    assert 'VERSION "0.6.10"' in cs.dbc_text()


def test_command_ids_and_enums_match_the_dbc():
    db = cs.database()
    for cmd, name in cs.CMD_NAMES.items():
        assert db.get_message_by_name(f"Axis0_{name}").frame_id == cmd
        # the DBC's axis 3 copy sits at 3 << 5 | cmd: the CANSimple id rule
        assert db.get_message_by_name(f"Axis3_{name}").frame_id == cs.arbitration_id(3, cmd)
    hb = db.get_message_by_name("Axis0_Heartbeat")
    state_choices = {str(v): int(k) for k, v in hb.get_signal_by_name("Axis_State").choices.items()}
    for st in cs.AxisState:
        assert state_choices[st.name] == st.value
    err_choices = {str(v): int(k) for k, v in hb.get_signal_by_name("Axis_Error").choices.items()}
    for e in cs.AxisError:
        assert err_choices[e.name] == e.value
    cm = db.get_message_by_name("Axis0_Set_Controller_Mode")
    modes = {str(v): int(k) for k, v in cm.get_signal_by_name("Control_Mode").choices.items()}
    for m in cs.ControlMode:
        assert modes[m.name] == m.value


@pytest.mark.parametrize(
    "msg",
    [
        cs.SetInputVel(1, 2.5, -0.25),
        cs.SetInputTorque(5, -7.75),
        cs.SetControllerMode(0, cs.ControlMode.TORQUE_CONTROL, cs.InputMode.PASSTHROUGH),
        cs.SetAxisState(63, cs.AxisState.CLOSED_LOOP_CONTROL),
        cs.SetLimits(2, 4.0, 20.0),
        cs.Estop(7),
        cs.ClearErrors(3, 0),
        cs.Heartbeat(1, int(cs.AxisError.WATCHDOG_TIMER_EXPIRED), cs.AxisState.IDLE, 0, True),
        cs.EncoderEstimates(9, -123.5, 3.25),
        cs.ErrorStatus(4, int(cs.AxisError.ESTOP_REQUESTED), int(cs.AxisError.ESTOP_REQUESTED)),
        cs.Torques(0, 1.5, -2.0),
        cs.Request(1, cs.Cmd.GET_ENCODER_ESTIMATES),
    ],
)
def test_round_trip(msg):
    frame = cs.encode(msg)
    assert frame.arbitration_id == (msg.node_id << 5) | (msg.cmd if isinstance(msg, cs.Request) else msg.CMD)
    back = cs.decode(frame)
    assert back == msg
    # and through a python-can Message
    assert cs.decode(cs.from_can_message(cs.to_can_message(frame))) == msg


def test_byte_layout_is_cansimple():
    # Set_Input_Vel: two little-endian float32 (vel, torque_ff), id 0x2D for node 1 (ODrive docs)
    f = cs.encode(cs.SetInputVel(1, -2.5, 0.25))
    assert f.arbitration_id == 0x2D
    assert f.data == struct.pack("<ff", -2.5, 0.25)
    hb = struct.pack("<IBBBB", 0x01000000, 8, 0, 1, 0)
    msg = cs.decode(cs.Frame(0x21, hb))
    assert msg == cs.Heartbeat(1, 0x01000000, 8, 0, True)
    assert cs.encode(cs.Estop(2)).data == b""


def test_short_frame_and_unknown_and_bad_ids():
    with pytest.raises(cs.CanSimpleError):
        cs.decode(cs.Frame(cs.arbitration_id(0, cs.Cmd.SET_INPUT_VEL), b"\x00\x00"))
    assert cs.decode(cs.Frame(cs.arbitration_id(0, 0x1F), b"")) is None  # DFU: not ours
    with pytest.raises(cs.CanSimpleError):
        cs.arbitration_id(64, 1)
    with pytest.raises(cs.CanSimpleError):
        cs.arbitration_id(1, 32)


def test_from_can_message_takes_only_standard_data_and_remote_frames():
    data = struct.pack("<ff", 1.0, 0.0)
    std = can.Message(arbitration_id=0x2D, data=data, is_extended_id=False)
    assert cs.from_can_message(std) == cs.Frame(0x2D, data)
    rtr = can.Message(arbitration_id=0x29, is_extended_id=False, is_remote_frame=True, dlc=8)
    assert cs.from_can_message(rtr) == cs.Frame(0x29, b"", is_remote=True)
    # an extended (29-bit) id is not CANSimple, even one whose low 11 bits read as Set_Input_Vel
    ext = can.Message(arbitration_id=0x2D, data=data, is_extended_id=True)
    assert cs.from_can_message(ext) is None
    assert cs.from_can_message(can.Message(arbitration_id=0x1ABC002D, data=data, is_extended_id=True)) is None
    err = can.Message(arbitration_id=0x2D, data=data, is_extended_id=False, is_error_frame=True)
    assert cs.from_can_message(err) is None

"""robots.fake_ur.rtde_wire: the RTDE wire format the fake UR controller speaks."""

from __future__ import annotations

import struct

from adaptforce.robots.fake_ur import rtde_wire as wire

# What the ur_rtde 1.6.5 clients asked for, recorded by running them against the fake with
# protocol logging on: RTDEReceiveInterface's output recipe (58 fields) and
# RTDEControlInterface's (13 fields). The fake must know the type of every one.
RECEIVE_RECIPE = (
    "timestamp target_q target_qd target_qdd target_current target_moment actual_q actual_qd actual_current "
    "joint_control_output actual_TCP_pose actual_TCP_speed actual_TCP_force target_TCP_pose target_TCP_speed "
    "actual_digital_input_bits joint_temperatures actual_execution_time robot_mode joint_mode safety_mode "
    "actual_tool_accelerometer speed_scaling target_speed_fraction actual_momentum actual_main_voltage "
    "actual_robot_voltage actual_robot_current actual_joint_voltage actual_digital_output_bits runtime_state "
    "standard_analog_input0 standard_analog_input1 standard_analog_output0 standard_analog_output1 "
    "robot_status_bits safety_status_bits ft_raw_wrench payload payload_cog payload_inertia "
    "output_int_register_2 output_int_register_12 output_int_register_13 output_int_register_14 "
    "output_int_register_15 output_int_register_16 output_int_register_17 output_int_register_18 "
    "output_int_register_19 output_double_register_12 output_double_register_13 output_double_register_14 "
    "output_double_register_15 output_double_register_16 output_double_register_17 output_double_register_18 "
    "output_double_register_19"
).split()
CONTROL_RECIPE = (
    "timestamp robot_status_bits safety_status_bits runtime_state output_int_register_0 output_int_register_1 "
    "output_int_register_2 output_double_register_0 output_double_register_1 output_double_register_2 "
    "output_double_register_3 output_double_register_4 output_double_register_5"
).split()


def test_every_field_the_clients_ask_for_has_a_type():
    assert len(RECEIVE_RECIPE) == 58
    for name in RECEIVE_RECIPE + CONTROL_RECIPE:
        assert name in wire.OUTPUT_TYPES, name


def test_recipe_packing_round_trips():
    types = ["DOUBLE", "VECTOR6D", "UINT32", "INT32", "VECTOR6INT32", "UINT64", "BOOL", "VECTOR3D", "UINT8"]
    values = [1.5, (1, 2, 3, 4, 5, 6), 7, -8, (1, -2, 3, -4, 5, -6), 2**40, True, (0.1, 0.2, 0.3), 255]
    st = wire.recipe_struct(types)
    # 8 + 48 + 4 + 4 + 24 + 8 + 1 + 24 + 1 bytes, no padding (big-endian '>').
    assert st.size == 122
    assert wire.unflatten(st.unpack(st.pack(*wire.flatten(values, types))), types) == [
        1.5, (1.0, 2.0, 3.0, 4.0, 5.0, 6.0), 7, -8, (1, -2, 3, -4, 5, -6), 2**40, True, (0.1, 0.2, 0.3), 255]


def test_package_header_counts_itself():
    pkg = wire.frame(wire.START, b"\x01")
    assert struct.unpack(">HB", pkg[:3]) == (4, ord("S")) and pkg[3:] == b"\x01"
    msg = wire.text_message("hello", "src", 2)
    assert msg[3] == 5 and msg[4:9] == b"hello" and msg[9] == 3 and msg[-1] == 2

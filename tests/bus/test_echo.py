"""The echo of the tool's own frames on an interface that does not mark it (python-can-remote):
the echo marker makes the listeners after it see it as the tool's own (``is_rx`` False)."""

import can

from canfftune.bus.echo import EchoMarker, echoes_unmarked


def _msg(can_id, data, is_rx=True):
    return can.Message(arbitration_id=can_id, data=data, is_extended_id=False, is_rx=is_rx)


def test_each_frame_sent_is_marked_once_and_a_cyclic_cob_id_always():
    echo = EchoMarker()
    echo.cyclic.add(0x080)
    echo.sent(_msg(0x601, b"\x40\x00\x10\x00\x00\x00\x00\x00"))
    first = _msg(0x601, b"\x40\x00\x10\x00\x00\x00\x00\x00")
    again = _msg(0x601, b"\x40\x00\x10\x00\x00\x00\x00\x00")  # another client's, the same bytes
    other = _msg(0x601, b"\x40\x41\x60\x00\x00\x00\x00\x00")
    answer = _msg(0x581, b"\x43\x00\x10\x00\x92\x01\x02\x00")
    sync = _msg(0x080, b"")
    frames = (first, again, other, answer, sync)
    for m in frames:
        echo.on_message_received(m)
    assert [m.is_rx for m in frames] == [False, True, True, True, False]


def test_only_interfaces_that_lose_the_flag_get_a_marker():
    bus = can.Bus(interface="virtual", channel="echo-test")
    try:
        assert not echoes_unmarked(bus)  # python-can's virtual bus marks its echoes
    finally:
        bus.shutdown()

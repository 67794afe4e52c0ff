"""Frames datagrams on the udp_hub: several frames per system call from a node, each frame still its own
on the medium (arbitration, timing, capture), forwarded together when they leave together, and a malformed
batch dropped whole — never a partial or invented frame."""

from __future__ import annotations

import time
from collections.abc import Callable

import can
import pytest

from drivers.can import open_bus
from drivers.can.udp_hub import (
    HEADER,
    KIND_FRAMES,
    MAX_BATCH,
    CanHub,
    datagram_kind,
    encode_frame,
    join_frames,
    split_frames,
)


def _msg(cid: int, data: bytes, **kw: object) -> can.Message:
    return can.Message(arbitration_id=cid, data=data, is_extended_id=False, **kw)  # type: ignore[arg-type]


def _until(cond: Callable[[], bool], timeout: float = 3.0) -> None:
    t_end = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < t_end, "condition not met in time"
        time.sleep(0.005)


def test_join_and_split_round_trip_and_a_single_frame_stays_a_frame() -> None:
    frames = [encode_frame(_msg(0x200 + i, bytes([i] * (i % 9)))) for i in range(5)]
    frames.append(encode_frame(can.Message(arbitration_id=0x10, is_remote_frame=True, dlc=3, is_extended_id=False)))
    buf = join_frames(frames)
    assert buf[1] == KIND_FRAMES and datagram_kind(buf) == KIND_FRAMES
    assert split_frames(buf) == frames
    assert join_frames(frames[:1]) == frames[0]
    with pytest.raises(ValueError):
        join_frames([])
    with pytest.raises(ValueError):
        join_frames(frames[:1] * (MAX_BATCH + 1))


def test_a_malformed_frames_datagram_is_refused_whole() -> None:
    a, b = encode_frame(_msg(0x201, b"\x01\x02")), encode_frame(_msg(0x202, b"\x03"))
    good = join_frames([a, b])
    bad = [
        good[:-1],  # the last frame cut short
        good + b"\x00",  # trailing byte
        HEADER.pack(1, KIND_FRAMES, 0, 3, 0) + a + b,  # says 3, carries 2
        HEADER.pack(1, KIND_FRAMES, 0, 0, 0),  # empty
        HEADER.pack(1, KIND_FRAMES, 1, 2, 0) + a + b,  # flags must be 0
        HEADER.pack(1, KIND_FRAMES, 0, 2, 7) + a + b,  # id must be 0
        HEADER.pack(1, KIND_FRAMES, 0, 2, 0) + a + HEADER.pack(1, 1, 0, 0, 0),  # a HELLO inside
        HEADER.pack(1, KIND_FRAMES, 0, 2, 0) + a + HEADER.pack(1, 0, 0, 2, 0x800) + b"\x00\x00",  # id range
        HEADER.pack(1, KIND_FRAMES, 0, 2, 0) + a + good,  # nested batch
    ]
    for buf in bad:
        assert split_frames(buf) is None, buf
        assert datagram_kind(buf) is None, buf


@pytest.mark.parametrize("bitrate", [None, 1_000_000], ids=["ideal", "medium"])
def test_send_many_reaches_every_other_node_as_separate_frames(bitrate: int | None) -> None:
    with CanHub("127.0.0.1:0", bitrate=bitrate, capture=100) as hub:
        a, b, c = (open_bus("udp_hub", hub.channel, 1_000_000) for _ in range(3))
        try:
            _until(lambda: hub.stats()["nodes_now"] == 3)
            # arrival order 0x203, 0x201, 0x202: on the medium the three arrive at once and compete by id
            sent = [_msg(0x203, b"\x03" * 8), _msg(0x201, b"\x01" * 8), _msg(0x202, b"\x02" * 8)]
            a.send_many(sent)  # type: ignore[attr-defined]
            for node in (b, c):
                got = [node.recv(2.0) for _ in range(3)]
                assert all(m is not None for m in got)
                ids = [m.arbitration_id for m in got if m is not None]
                if bitrate is None:
                    assert ids == [0x203, 0x201, 0x202]  # ideal: as sent
                else:
                    assert ids == [0x201, 0x202, 0x203]  # arbitration, as if three boards' frames collided
                for m in got:
                    assert m is not None and bytes(m.data) == bytes([m.arbitration_id & 0xF]) * 8
                assert node.recv(0.05) is None
            assert a.recv(0.05) is None  # never hears itself
            st = hub.stats()
            assert st["frames_forwarded"] == 6 and st["bad_datagrams"] == 0
            cap = hub.captured_messages()
            assert len(cap) == 3
            if bitrate is not None:  # each frame has its own time on the wire, 135 us apart at 1 Mbit/s
                dt = [cap[k + 1].timestamp - cap[k].timestamp for k in range(2)]
                assert all(d == pytest.approx(135e-6, abs=1e-9) for d in dt)
        finally:
            for n in (a, b, c):
                n.shutdown()


def test_a_batch_with_a_frame_classic_can_cannot_carry_loses_only_that_frame() -> None:
    with CanHub("127.0.0.1:0") as hub:
        a, b = (open_bus("udp_hub", hub.channel, 1_000_000) for _ in range(2))
        try:
            _until(lambda: hub.stats()["nodes_now"] == 2)
            long = can.Message(arbitration_id=0x300, data=bytes(12), is_extended_id=False)  # 12 bytes, not FD
            a.send_many([_msg(0x301, b"\x01"), long, _msg(0x302, b"\x02")])  # type: ignore[attr-defined]
            got = [b.recv(2.0) for _ in range(2)]
            assert [m.arbitration_id for m in got if m is not None] == [0x301, 0x302]
            assert b.recv(0.05) is None
            assert hub.stats()["refused_too_long"] == 1
        finally:
            a.shutdown()
            b.shutdown()


def test_board_link_sends_its_setpoints_in_one_datagram_with_the_same_frames() -> None:
    """What the boards receive is frame for frame what one send per board would give."""
    from controller.config import load_config
    from controller.service.boards_layout import layout_from_config
    from drivers.can.link import BoardLink

    layout = layout_from_config(load_config())
    with CanHub("127.0.0.1:0") as hub:
        ctl, sniff = (open_bus("udp_hub", hub.channel, 1_000_000) for _ in range(2))
        try:
            _until(lambda: hub.stats()["nodes_now"] == 2)
            calls: list[int] = []
            link = BoardLink(ctl, layout)
            inner = link._send_many
            assert inner is not None

            def counting(msgs: list[can.Message]) -> None:
                calls.append(len(msgs))
                inner(msgs)

            link._send_many = counting
            link.send_setpoints([1.0, 1.5, 2.0], [2.0, 1.5, 1.0])
            got = [sniff.recv(2.0) for _ in range(3)]
            assert calls == [3]
            virt = can.Bus(interface="virtual", channel="batch-ref", receive_own_messages=True)
            try:
                ref = BoardLink(virt, layout)
                ref.send_setpoints([1.0, 1.5, 2.0], [2.0, 1.5, 1.0])
                want = [virt.recv(1.0) for _ in range(3)]
            finally:
                virt.shutdown()
            assert [(m.arbitration_id, bytes(m.data)) for m in got if m is not None] == \
                [(m.arbitration_id, bytes(m.data)) for m in want if m is not None]
        finally:
            ctl.shutdown()
            sniff.shutdown()

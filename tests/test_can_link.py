"""BoardLink back to back with the simulated boards on the virtual bus: feedback, lifecycle, every
bad-frame reason, fault injection and the board watchdog."""

from __future__ import annotations

import itertools
import random
from collections.abc import Iterator
from dataclasses import dataclass

import can
import pytest

from drivers.can import BoardLayout, BoardLink, BoardState, ErrorCode, NmtCommand, open_bus
from drivers.can import protocol as p
from drivers.can.codec import EncoderFbCodec, HeartbeatCodec, PressureFbCodec, ValveCmdCodec
from sim.boards import SimBoards
from sim.boards.fake_plant import FakePlant

_channels = itertools.count()
DT = 0.002


@dataclass
class Rig:
    link: BoardLink
    sim: SimBoards
    plant: FakePlant
    raw: can.BusABC  # a third node on the bus, for injecting frames
    layout: BoardLayout
    t: float = 0.0

    def cycle(self, n: int = 1, setpoints: tuple[list[float], list[float]] | None = ([1.0, 2.0, 3.0],
                                                                                      [0.5, 1.5, 2.5]),
              sync: bool = True) -> None:
        """n lock-step control cycles: poll, send, boards react, time advances."""
        for _ in range(n):
            self.link.poll(self.t)
            if setpoints is not None:
                self.link.send_setpoints(*setpoints)
            if sync:
                self.link.send_sync()
            self.sim.process(self.t)
            self.t += DT
        self.link.poll(self.t)

    def inject(self, can_id: int, data: bytes | bytearray, **kw: bool) -> None:
        self.raw.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=kw.pop("ext", False), **kw))


@pytest.fixture
def rig() -> Iterator[Rig]:
    ch = f"test-can-link-{next(_channels)}"
    layout = BoardLayout()
    buses = [open_bus("virtual", ch, 1_000_000) for _ in range(3)]
    plant = FakePlant()
    plant.q = [0.1, -0.25, 0.5]
    r = Rig(BoardLink(buses[0], layout), SimBoards(buses[1], plant, layout), plant, buses[2], layout)
    r.sim.process(0.0)  # boot-up heartbeats
    r.link.poll(0.0)
    while r.raw.recv(0.0) is not None:
        pass
    yield r
    for b in buses:
        b.shutdown()


def _flat(pairs: list[tuple[float, float]]) -> list[float]:
    return [x for pair in pairs for x in pair]


def _start(r: Rig) -> None:
    r.link.send_nmt(NmtCommand.START)
    r.cycle(5)
    while r.raw.recv(0.0) is not None:
        pass


def test_boot_start_and_feedback(rig: Rig) -> None:
    assert all(b.state == BoardState.INIT and b.alive for b in rig.link.boards.values())
    rig.cycle(3)
    assert rig.link.encoder is None  # pre-operational boards send no feedback
    assert rig.plant.valves == [(1.5, 1.5)] * 3  # ...and hold the safe pressures, ignoring commands
    _start(rig)
    rig.cycle(60)  # past a heartbeat period
    link = rig.link
    assert link.all_operational()
    assert link.feedback_fresh(rig.t)
    assert link.encoder is not None and link.encoder.q == pytest.approx((0.1, -0.25, 0.5), abs=5e-5)
    assert _flat([(pr.p_ag_bar, pr.p_ant_bar) for pr in link.pressure if pr]) == pytest.approx(
        [1.0, 0.5, 2.0, 1.5, 3.0, 2.5], abs=2e-4)
    assert _flat(rig.plant.valves) == pytest.approx([1.0, 0.5, 2.0, 1.5, 3.0, 2.5], abs=1e-4)
    assert link.drops == 0 and link.counters["lost_frames"] == 0
    assert rig.sim.counters["cmd_ok"] == 3 * 65 and rig.sim.counters["crc"] == 0


def test_nan_setpoint_becomes_the_safe_pressure(rig: Rig) -> None:
    _start(rig)
    rig.cycle(2, setpoints=([float("nan"), 2.0, 9.0], [0.5, float("nan"), -1.0]))
    assert rig.plant.valves[0] == pytest.approx((1.5, 0.5))
    assert rig.plant.valves[1] == pytest.approx((2.0, 1.5))
    assert rig.plant.valves[2] == pytest.approx((6.5535, 0.0))  # saturated, never wrapped


def test_feedback_divider_sends_pressures_every_nth_sync() -> None:
    from drivers.can import ValveBoardSpec

    layout = BoardLayout(valve=(ValveBoardSpec(1, 0, feedback_divider=4), ValveBoardSpec(2, 1),
                                ValveBoardSpec(3, 2, feedback_divider=2)))
    ch = f"test-can-link-{next(_channels)}"
    a, b, spy = (open_bus("virtual", ch, 1_000_000) for _ in range(3))
    try:
        r = Rig(BoardLink(a, layout), SimBoards(b, FakePlant(), layout), FakePlant(), spy, layout)
        r.link.send_nmt(NmtCommand.START)
        r.cycle(40)
        ids = [m.arbitration_id for m in iter(lambda: spy.recv(0.0), None)]
        syncs = ids.count(p.SYNC_ID)
        assert syncs == 40
        assert (ids.count(0x281), ids.count(0x282), ids.count(0x283), ids.count(0x18A)) == (10, 40, 20, 40)
    finally:
        for bus in (a, b, spy):
            bus.shutdown()


def test_every_bad_frame_reason_is_counted_and_dropped(rig: Rig) -> None:
    _start(rig)
    rig.cycle(3, setpoints=None)
    link = rig.link
    good = link.pressure[0]
    assert good is not None
    fb = PressureFbCodec(1)
    base = link.counters.copy()

    def delta() -> dict[str, int]:
        return {k: v - base[k] for k, v in link.counters.items() if v != base[k]}

    # board 1 falls silent; after feedback_timeout the link resynchronises on any counter
    rig.sim.faults(1).silent = True
    rig.t += 0.03
    k = link.send_sync(rig.t)
    rig.inject(fb.can_id, fb.encode(k, 0, 3.3, 3.3))
    link.poll(rig.t)
    assert link.pressure[0] is not None and link.pressure[0].p_ag_bar == pytest.approx(3.3)
    assert link.pressure[0].sync == k and link.pressure[0].sample_time == rig.t
    base = link.counters.copy()

    k1 = link.send_sync(rig.t)
    bad = fb.encode(k1, 0, 9.0, 9.0)
    bad[0] ^= 0x01
    rig.inject(fb.can_id, bad)  # corrupted
    rig.inject(fb.can_id, fb.encode(k, 0, 4.0, 4.0))  # repeated counter (the same SYNC answered twice)
    rig.inject(fb.can_id, fb.encode(k1, 0, 4.0, 4.0)[:5])  # wrong length
    rig.inject(0x555, b"\x00" * 8)  # nobody's id
    rig.inject(fb.can_id, fb.encode(k1, 0, 4.0, 4.0), ext=True)  # right number, extended id
    rig.inject(fb.can_id, b"", is_remote_frame=True)  # remote request
    rig.inject(PressureFbCodec(2).can_id, fb.encode(k1, 0, 4.0, 4.0))  # board 1's frame on board 2's id
    rig.inject(0x40, b"\x00" * 8, is_error_frame=True)  # bus-off error class
    assert link.poll(rig.t) == 0
    assert delta() == {"crc": 2, "counter_repeat": 1, "wrong_length": 1, "unexpected_id": 3, "error_frame": 1}
    assert link.pressure[0] is not None and link.pressure[0].p_ag_bar == pytest.approx(3.3)  # untouched
    assert link.health.bus_off and not link.health.ok

    base = link.counters.copy()
    for _ in range(3):
        k2 = link.send_sync(rig.t)
    rig.inject(fb.can_id, fb.encode(k2, 0, 5.0, 5.0))  # the answers to k1 and the two SYNCs after it lost
    link.poll(rig.t)
    assert delta() == {"counter_jump": 1, "lost_frames": 3, "rx_ok": 1}
    assert link.pressure[0] is not None and link.pressure[0].p_ag_bar == pytest.approx(5.0)


def test_late_and_unsolicited_replies_are_counted_by_reason_and_not_used(rig: Rig) -> None:
    _start(rig)
    link = rig.link
    enc = EncoderFbCodec(10)
    rig.sim.faults(10).silent = True
    base = link.counters.copy()
    k0 = link.sync_counter
    ks = [link.send_sync(rig.t + 0.001 * i) for i in range(1, 5)]  # four SYNCs nobody answers yet
    rig.inject(enc.can_id, enc.encode(ks[0], 0, 0.3, 0.3, 0.3))  # answers a SYNC 3 before the newest
    rig.inject(enc.can_id, enc.encode(ks[2], 0, 0.2, 0.2, 0.2))  # the one before the newest: on time
    link.poll(rig.t + 0.005)
    c = {k: v - base[k] for k, v in link.counters.items() if v != base[k]}
    assert c["late_reply"] == 1 and c["late_reply_cycles"] == 2
    assert link.encoder is not None and link.encoder.q == pytest.approx((0.2, 0.2, 0.2))
    assert link.encoder.sync == ks[2] and link.encoder.sample_time == pytest.approx(rig.t + 0.003)
    rig.inject(enc.can_id, enc.encode(ks[1], 0, 0.9, 0.9, 0.9))  # older than the one accepted: late
    link.poll(rig.t + 0.005)
    assert link.counters["late_reply"] - base["late_reply"] == 2
    assert link.encoder.q == pytest.approx((0.2, 0.2, 0.2))
    other = open_bus("virtual", getattr(rig.link.bus, "channel_id"), 1_000_000)  # noqa: B009 (not on BusABC)
    try:
        fresh = BoardLink(other, rig.layout)  # a link that never sent a SYNC: every reply is unsolicited
        rig.inject(enc.can_id, enc.encode(k0, 0, 0.1, 0.1, 0.1))
        fresh.poll(rig.t)
        assert fresh.encoder is None and fresh.counters["unsolicited_reply"] == 1
    finally:
        other.shutdown()
    assert sorted({1, 240} | {p.sync_next(240)}) == [1, 240]  # the SYNC counter wraps 240 -> 1


def test_sync_counter_runs_1_to_240() -> None:
    ch = f"test-can-link-{next(_channels)}"
    a, spy = open_bus("virtual", ch, 1_000_000), open_bus("virtual", ch, 1_000_000)
    try:
        link = BoardLink(a, BoardLayout())
        seen = []
        for _ in range(500):
            link.send_sync()
            m = spy.recv(0.0)
            assert m is not None and m.arbitration_id == p.SYNC_ID and len(m.data) == 1
            seen.append(m.data[0])
        assert seen[:3] == [1, 2, 3] and min(seen) == 1 and max(seen) == 240
        assert seen[239:242] == [240, 1, 2]
    finally:
        a.shutdown()
        spy.shutdown()


def test_error_passive_and_restart_from_error_frames(rig: Rig) -> None:
    rig.inject(0x004, bytes([0, 0x30, 0, 0, 0, 0, 0, 0]), is_error_frame=True)  # controller: tx/rx passive
    rig.link.poll(rig.t)
    assert rig.link.health.error_passive and not rig.link.health.bus_off
    rig.inject(0x040, bytes(8), is_error_frame=True)
    rig.link.poll(rig.t)
    assert rig.link.health.bus_off
    rig.inject(0x100 | 0x004, bytes([0, 0x40, 0, 0, 0, 0, 0, 0]), is_error_frame=True)  # restarted, active
    rig.link.poll(rig.t)
    assert rig.link.health.ok and not rig.link.health.error_passive


def test_random_garbage_never_raises(rig: Rig) -> None:
    _start(rig)
    rng = random.Random(5)
    ids = [0x000, 0x080, 0x081, 0x181, 0x182, 0x183, 0x18A, 0x201, 0x701, 0x70A, 0x7FF, 0x123]
    for _ in range(400):
        n = rng.randrange(9)
        rig.inject(rng.choice(ids), bytes(rng.randrange(256) for _ in range(n)))
    rig.link.poll(rig.t)
    rig.sim.process(rig.t)
    assert rig.link.drops > 300


def test_stale_feedback_and_lost_heartbeat(rig: Rig) -> None:
    _start(rig)
    link = rig.link
    assert link.feedback_fresh(rig.t)
    rig.t += 0.030  # > feedback_timeout 20 ms without SYNC
    link.poll(rig.t)
    assert not link.feedback_fresh(rig.t) and link.encoder_age(rig.t) > 0.02
    assert link.counters["stale_encoder"] == 1 and link.counters["stale_pressure"] == 3
    link.poll(rig.t + 0.001)
    assert link.counters["stale_encoder"] == 1  # one count per stale episode
    rig.sim.faults(2).silent = True
    rig.cycle(200)  # 0.4 s > heartbeat timeout
    assert not link.boards[2].alive and link.boards[1].alive
    assert link.counters["heartbeat_lost"] == 1
    assert link.pressure_age(1, rig.t) > 0.3 and link.pressure_age(0, rig.t) < 0.01


def test_the_callers_own_stall_is_not_stale_feedback_but_a_silent_board_still_is(rig: Rig) -> None:
    _start(rig)
    link = rig.link

    def cycles(n: int) -> None:  # as the service does it: SYNC stamped with the cycle's clock
        for _ in range(n):
            link.poll(rig.t)
            link.send_setpoints([1.0, 2.0, 3.0], [0.5, 1.5, 2.5])
            link.send_sync(rig.t)
            rig.sim.process(rig.t)
            rig.t += DT

    cycles(10)
    # the caller stalls 40 ms between its poll and its SYNC, then runs the next cycle at once: the answer to
    # that SYNC is not in yet, and the newest feedback is from before the stall
    link.poll(rig.t)
    rig.t += 0.040
    link.send_sync(rig.t)
    rig.t += 0.0002
    link.poll(rig.t)
    assert link.encoder is not None and rig.t - link.encoder.rx_time > 0.04  # old, but no SYNC went unanswered
    assert link.feedback_fresh(rig.t) and link.encoder_age(rig.t) < 0.001
    assert link.counters["stale_encoder"] == 0 and link.counters["stale_pressure"] == 0
    rig.sim.process(rig.t)
    cycles(5)
    rig.sim.faults(10).silent = True  # the encoder board dies while SYNCs keep going out
    cycles(9)
    assert link.feedback_fresh(rig.t)
    cycles(3)  # 24 ms > the 20 ms timeout
    assert not link.feedback_fresh(rig.t) and link.counters["stale_encoder"] == 1
    assert link.encoder_age(rig.t) > 0.02


def test_injected_bad_crc_and_frozen_counter_are_rejected(rig: Rig) -> None:
    _start(rig)
    rig.sim.faults(10).bad_crc = True
    rig.sim.faults(3).frozen_counter = True
    base = rig.link.counters.copy()
    rig.cycle(20)
    c = rig.link.counters
    assert c["crc"] - base["crc"] == 20
    assert c["counter_repeat"] - base["counter_repeat"] == 20  # frozen at the last value sent
    assert rig.link.encoder_age(rig.t) > 0.03 and rig.link.pressure_age(2, rig.t) > 0.03
    assert rig.link.pressure_age(0, rig.t) < 0.01
    assert not rig.link.feedback_fresh(rig.t)
    rig.sim.faults(10).bad_crc = False
    rig.cycle(2)
    assert rig.link.encoder_age(rig.t) < 0.01


def test_board_rejects_bad_commands_and_flags_them(rig: Rig) -> None:
    _start(rig)
    cmd = ValveCmdCodec(2)
    before = rig.plant.valves[1]
    bad = cmd.encode(0, 4.0, 4.0)
    bad[2] ^= 0xFF
    rig.inject(cmd.can_id, bad)
    rig.inject(cmd.can_id, cmd.encode(0, 4.0, 4.0)[:4])
    rig.sim.process(rig.t)
    assert rig.plant.valves[1] == before
    assert rig.sim.counters["crc"] == 1 and rig.sim.counters["wrong_length"] == 1
    assert rig.sim.error(2) == ErrorCode.COMMAND_CRC
    rig.cycle(1)
    pr = rig.link.pressure[1]
    assert pr is not None and pr.status & p.STATUS_CMD_ERROR
    rig.cycle(1)
    pr = rig.link.pressure[1]
    assert pr is not None and not pr.status & p.STATUS_CMD_ERROR


def test_watchdog_drives_safe_pressures_and_latches(rig: Rig) -> None:
    _start(rig)
    rig.cycle(10, setpoints=([3.0, 3.0, 3.0], [0.2, 0.2, 0.2]))
    assert _flat(rig.plant.valves) == pytest.approx([3.0, 0.2] * 3)
    rig.cycle(30, setpoints=None)  # SYNC keeps coming, commands stop: 60 ms > 50 ms watchdog
    assert rig.plant.valves == [(1.5, 1.5)] * 3
    assert all(rig.sim.state(n) == BoardState.SAFE for n in (1, 2, 3))
    assert rig.sim.state(10) == BoardState.OPERATIONAL  # the encoder board has no valves
    rig.cycle(60)  # commands again: ignored, SAFE is latched
    assert rig.plant.valves == [(1.5, 1.5)] * 3
    link = rig.link
    assert {f.node_id for f in link.faults} == {1, 2, 3}
    ev = link.faults[0]
    assert ev.error_code == ErrorCode.COMMAND_TIMEOUT and ev.state == BoardState.SAFE and 50 <= ev.detail <= 56
    assert link.boards[1].state == BoardState.SAFE and link.boards[1].error_code == ErrorCode.COMMAND_TIMEOUT
    assert all(pr is not None and pr.status & p.STATUS_SAFE_PRESSURE for pr in link.pressure)
    assert link.encoder is not None  # feedback continues in SAFE
    link.send_nmt(NmtCommand.START, node=2)
    rig.cycle(60)
    assert rig.sim.state(2) == BoardState.OPERATIONAL and rig.sim.state(1) == BoardState.SAFE
    assert rig.plant.valves[1] == pytest.approx((2.0, 1.5))
    assert link.boards[2].state == BoardState.OPERATIONAL and link.boards[2].error_code == 0


def test_nmt_stop_and_reset(rig: Rig) -> None:
    _start(rig)
    rig.link.send_nmt(NmtCommand.STOP, node=1)
    rig.cycle(2)
    assert rig.sim.state(1) == BoardState.STOPPED and rig.plant.valves[0] == (1.5, 1.5)
    rig.link.send_nmt(NmtCommand.RESET_NODE)
    rig.cycle(60)
    assert all(rig.sim.state(n) == BoardState.PRE_OPERATIONAL for n in (1, 2, 3, 10))
    assert rig.link.boards[10].state == BoardState.PRE_OPERATIONAL
    rig.link.send_nmt(NmtCommand.START)
    rig.cycle(3)
    # counters restarted at boot-up: the link resynchronised instead of calling them repeats
    assert rig.link.counters["counter_repeat"] == 0 and rig.link.feedback_fresh(rig.t)


class _BrokenBus(can.BusABC):
    def __init__(self) -> None:
        super().__init__(channel="broken")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        raise can.CanOperationError("tx buffer full")

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        raise can.CanOperationError("interface gone")


def test_transmit_and_receive_errors_are_counted_not_raised() -> None:
    link = BoardLink(_BrokenBus(), BoardLayout())
    link.send_sync()
    link.send_setpoints([1, 1, 1], [1, 1, 1])
    link.send_nmt(NmtCommand.START)
    assert link.poll(0.0) == 0
    assert link.counters["tx_error"] == 5 and link.counters["rx_error"] == 1


def test_encoder_and_heartbeat_decoding_from_raw_frames(rig: Rig) -> None:
    enc, hb = EncoderFbCodec(10), HeartbeatCodec(3)
    k = rig.link.send_sync(rig.t)
    rig.inject(enc.can_id, enc.encode(k, 0, 1.0, -1.0, 3.5))
    rig.inject(hb.can_id, hb.encode(BoardState.FAULT, ErrorCode.SENSOR_FAULT))
    assert rig.link.poll(rig.t) == 2
    assert rig.link.encoder is not None
    assert rig.link.encoder.q == pytest.approx((1.0, -1.0, 3.2767)) and rig.link.encoder.status == 0
    assert rig.link.boards[3].state == BoardState.FAULT and rig.link.boards[3].error_code == 5
    assert rig.link.boards[3].nmt_state == p.NmtState.PRE_OPERATIONAL  # CiA 301 view of a faulted board
    k = rig.link.send_sync(rig.t)
    rig.inject(enc.can_id, enc.encode(k, 0, 0.5, float("nan"), 0.25))  # joint 2's sensor failed
    rig.link.poll(rig.t)
    # the failed joint keeps its last good value; the status says a sensor failed
    assert rig.link.encoder.q == pytest.approx((0.5, -1.0, 0.25)) and rig.link.encoder.status == p.STATUS_SENSOR_FAULT


def test_a_board_of_another_protocol_version_is_refused_clearly(rig: Rig) -> None:
    from drivers.can.e2e import crc8_j1850

    hb_id = p.HEARTBEAT_BASE + 2
    body = bytes([3, BoardState.OPERATIONAL, 0])  # protocol 1: CRC, counter, state, error
    rig.inject(hb_id, bytes([crc8_j1850(bytes([hb_id & 0xFF, hb_id >> 8]) + body)]) + body)
    rig.inject(p.HEARTBEAT_BASE + 3, bytes([5, 5, 0, 3]))  # a future protocol 3
    rig.link.poll(rig.t)
    b2, b3 = rig.link.boards[2], rig.link.boards[3]
    assert (b2.protocol_version, b2.state, b2.error_code) == (1, BoardState.FAULT, ErrorCode.PROTOCOL_VERSION)
    assert (b3.protocol_version, b3.state) == (3, BoardState.FAULT)
    assert rig.link.counters["protocol_version"] == 2 and not rig.link.all_operational()


def test_board_refuses_a_protocol_1_controller(rig: Rig) -> None:
    from drivers.can.e2e import crc8_j1850

    _start(rig)
    cid = p.VALVE_CMD_BASE + 1
    body = bytes([5, 0x10, 0x27, 0x10, 0x27])  # protocol 1 VALVE_CMD: counter 5, 1.0 / 1.0 bar
    rig.inject(cid, bytes([crc8_j1850(bytes([cid & 0xFF, cid >> 8]) + body)]) + body)
    rig.sim.process(rig.t)
    assert rig.sim.error(1) == ErrorCode.PROTOCOL_VERSION and rig.sim.counters["protocol_version"] == 1
    rig.link.poll(rig.t)
    ev = rig.link.faults[-1]
    assert (ev.node_id, ev.error_code, ev.detail, ev.emcy_code) == (1, ErrorCode.PROTOCOL_VERSION, 1, 0x8200)


def test_emcy_is_cia301_and_start_sends_the_error_reset(rig: Rig) -> None:
    _start(rig)
    rig.cycle(30, setpoints=None)  # watchdog trips
    link = rig.link
    ev = link.faults[-1]
    assert ev.emcy_code == 0x8250 and ev.error_register & 0x11 == 0x11
    link.send_nmt(NmtCommand.START)
    rig.cycle(2)
    assert link.counters["emcy_reset"] == 3  # the three valve boards cleared their error


def test_can_fd_bus_carries_the_cyclic_frames_as_fd() -> None:
    ch = f"test-can-link-{next(_channels)}"
    layout = BoardLayout(can_fd=True)
    a, b, spy = (open_bus("virtual", ch, 1_000_000) for _ in range(3))
    try:
        plant = FakePlant()
        plant.q = [0.2, 0.1, -0.1]
        r = Rig(BoardLink(a, layout), SimBoards(b, plant, layout), plant, spy, layout)
        r.sim.process(0.0)
        r.link.send_nmt(NmtCommand.START)
        r.cycle(60)
        assert r.link.all_operational() and r.link.feedback_fresh(r.t) and r.link.drops == 0
        assert r.link.encoder is not None and r.link.encoder.q == pytest.approx((0.2, 0.1, -0.1), abs=5e-5)
        frames = list(iter(lambda: spy.recv(0.0), None))
        fd_ids = {m.arbitration_id for m in frames if m.is_fd and m.bitrate_switch}
        classic = {m.arbitration_id for m in frames if not m.is_fd}
        assert fd_ids == {0x18A, 0x201, 0x202, 0x203, 0x281, 0x282, 0x283}
        assert {p.SYNC_ID, p.NMT_ID, 0x701} <= classic  # CiA 301 frames stay classic
    finally:
        for bus in (a, b, spy):
            bus.shutdown()
    # a classic link refuses FD frames
    ch = f"test-can-link-{next(_channels)}"
    c, d = open_bus("virtual", ch, 1_000_000), open_bus("virtual", ch, 1_000_000)
    try:
        link = BoardLink(c, BoardLayout())
        link.send_sync()
        enc = EncoderFbCodec(10)
        d.send(can.Message(arbitration_id=enc.can_id, data=enc.encode(1, 0, 0, 0, 0), is_fd=True,
                           is_extended_id=False))
        link.poll(0.0)
        assert link.encoder is None and link.counters["unexpected_id"] == 1
    finally:
        c.shutdown()
        d.shutdown()


def test_kernel_filters_only_on_socketcan() -> None:
    """socketcan gets the link's receive ids as kernel filters; other interfaces are left to the link's own
    id lookup (python-can would filter them in software on every frame)."""
    import can

    from drivers.can.link import install_kernel_filters

    class SocketcanBus(can.BusABC):  # stands in for python-can's class of that name (no socketcan here)
        def __init__(self) -> None:
            super().__init__(channel="fake")
            self.applied: list[dict[str, object]] | None = None

        def send(self, msg: can.Message, timeout: float | None = None) -> None:
            return None

        def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
            return None, True

        def _apply_filters(self, filters: object) -> None:
            self.applied = list(filters) if filters else None  # type: ignore[call-overload]

    fake = SocketcanBus()
    assert install_kernel_filters(fake, [0x181, 0x701, 0x081])
    assert fake.applied == [{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in (0x081, 0x181, 0x701)]
    virtual = can.Bus(interface="virtual", channel="kernel-filter-test", receive_own_messages=False)
    try:
        assert not install_kernel_filters(virtual, [0x181])
        assert virtual.filters is None
    finally:
        virtual.shutdown()

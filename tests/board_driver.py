"""A minimal controller for board tests: absolute deadlines, NMT START for any board that (re)boots, then
SYNC + setpoints every cycle; used in-process (test_can_simplant) and as a separate process
(test_can_two_processes)."""

from __future__ import annotations

import time

from drivers.can import BoardLink, BoardState, NmtCommand

SETPOINTS = ([2.0, 2.5, 1.0], [1.0, 0.5, 2.0])  # agonist > antagonist on joints 0, 1, the reverse on 2


def drive_boards(link: BoardLink, seconds: float, period: float) -> bool:
    """Run the cycle for ``seconds``; True if every board was OPERATIONAL with fresh feedback at some cycle."""
    t0 = time.monotonic()
    nxt = t0
    operational = False
    while (now := time.monotonic()) - t0 < seconds:
        link.send_sync(now)  # as the service: SYNC on the deadline, then the previous SYNC's answers
        link.poll(now)
        if any(b.alive and b.state in (BoardState.INIT, BoardState.PRE_OPERATIONAL) for b in link.boards.values()):
            link.send_nmt(NmtCommand.START)  # a board (re)booted after our START: start it again
        link.send_setpoints(*SETPOINTS)
        operational = operational or (link.all_operational() and link.feedback_fresh(now))
        nxt += period
        if nxt < now:
            nxt = now + period
        time.sleep(max(0.0, nxt - time.monotonic()))
    time.sleep(0.02)
    link.poll(time.monotonic())
    return operational

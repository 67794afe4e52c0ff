# The control loop at 1 kHz. At 1 Mbit/s the default frame set (SYNC, 3 valve setpoints, encoder and 3 pressure
# feedback frames every cycle) is 89 % of the bus in the worst case, above the 75 % budget, so the valve boards
# send pressure feedback every 2nd SYNC (500 Hz, still 25x faster than the 50 ms valve lag): 72 % of the bus.
# Check it with:  softarm check-config config/examples/1khz.yaml
loop:
  rate_hz: 1000
boards:
  valve:
    - {node_id: 1, joint: 0, feedback_divider: 2}
    - {node_id: 2, joint: 1, feedback_divider: 2}
    - {node_id: 3, joint: 2, feedback_divider: 2}

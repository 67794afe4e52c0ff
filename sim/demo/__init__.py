"""``softarm demo``: the real-time multi-process Fig. 12 run (its processes, the truth side channel, report and
plots) and the lock-step demo. May import every other sim room.
"""

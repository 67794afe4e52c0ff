"""Starting simulation processes: the udp_hub CAN medium as its own process, throw-away network namespaces.
Imports nothing of sim but itself.
"""

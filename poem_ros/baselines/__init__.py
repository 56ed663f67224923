"""
Offline-RL baselines from d3rlpy (the optional extra ``poem_ros[baselines]``).

Fitted to our bags.
"""

"""What every experiment runs on: the one rollout path and the fixed participants.

It sits below ``data/``, ``sysid/`` and ``eval/`` (it imports only ``hmpc.config``, ``hmpc.keys``
and ``hmpc.envs``), so collection, system identification, training and evaluation share it
without an import that runs back up the layers.
"""

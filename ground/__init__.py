"""umca.ground: the ground side, for an operator's or a developer's machine, never the vehicle.

``console`` (``umca console``, the operator's live map), ``inject_cli`` (``umca inject``, one
operator event over MQTT), ``demo_cli`` (``umca demo``: broker, simulated vehicle, agent, events)
and ``render`` (the plots). It is its own distribution, ``umca-ground`` (``ground/pyproject.toml``):
``pip install umca`` on a companion computer carries none of it; ``umca[console]`` and
``umca[demo]`` bring it in. It imports the agent's contract and configuration, never the reverse.
"""

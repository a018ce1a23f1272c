"""The built-in simulated vehicle: a point-mass multicopter that speaks real MAVLink 2.

Layers, from the inside out:

- :mod:`geo`, :mod:`world`, :mod:`flavour`: plain helpers and the PX4/ArduPilot differences.
- :mod:`missions`: stored plans, item validation and the mission-transfer state machine.
- :mod:`vehicle`: physics, flight modes, mission execution and commands, in simulated time.
- :mod:`trace`: the ground-truth JSON-lines trace.
- :mod:`server`: the asyncio UDP links that turn MAVLink into vehicle calls and back.
- :mod:`harness`: start the simulator as a subprocess for tests and tools.

Everything except :mod:`server` and :mod:`harness` is synchronous and free of I/O.
"""

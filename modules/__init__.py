"""The eight UMCA modules and the mission model they share.

Pure and synchronous: typed values in, typed values out; no asyncio, sockets, clocks or globals.
Nothing here imports :mod:`agent`, ``mavsdk``, ``pymavlink`` or ``aiomqtt`` (a test enforces it).
"""

"""UMCA onboard runtime: everything that does I/O (MAVSDK, MQTT, files, the command line).

The pure planning and supervision core lives in :mod:`modules`; this package wires it to the
outside world at the edges.
"""

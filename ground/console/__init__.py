"""``umca console``: the operator console, a live web map of every vehicle under one broker.

``hub`` is the message handling (no sockets: unit-tested alone), ``server`` the aiohttp + MQTT
wiring, ``cli`` the command line, ``static/`` the page (with a vendored Leaflet) as package data.
The console needs the ``console`` extra (aiohttp) and is part of ``umca-ground``; the onboard agent
never imports it.
"""

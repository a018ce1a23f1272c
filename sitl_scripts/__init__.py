"""Stand-ins for the outside world: the built-in simulated vehicle, SITL launchers, the event injector."""

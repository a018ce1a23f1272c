"""The simulated vehicle's physics: a point-mass multicopter with wind and gusts, its battery, GPS
noise, and the braking point its modes stop at. A part of
:class:`~umca.sitl_scripts.sim.vehicle.Vehicle`, which holds the state these methods use."""

from __future__ import annotations

import math

from .state import (
    CRITICAL,
    LAND_ALT_LOW,
    WARNING,
    G,
)


class Physics:
    """Mixin of :class:`Vehicle`: how it moves and what that costs."""

    @staticmethod
    def _wind_vector(speed: float, from_deg: float) -> tuple[float, float]:
        to = math.radians(from_deg + 180.0)
        return speed * math.sin(to), speed * math.cos(to)

    def _braking_point(self) -> tuple[float, float, float]:
        acc = self.limits()[0]
        vx, vy = self.vel[0], self.vel[1]
        v = math.hypot(vx, vy)
        d = v * v / (2 * acc) if acc > 0 else 0.0
        if v > 0.01:
            return (self.pos[0] + vx / v * d, self.pos[1] + vy / v * d, max(self.pos[2], 0.0))
        return (self.pos[0], self.pos[1], self.pos[2])

    def _physics(self, dt: float) -> None:
        acc_max, climb, descent, land_speed = self.limits()
        self._update_gust(dt)
        if not self.armed or self.setpoint is None:
            if self.airborne and not self.armed:  # free fall with drag
                self.vel[2] = max(self.vel[2] - G * dt, -15.0)
                self.vel[0] *= 0.98
                self.vel[1] *= 0.98
            elif self.airborne:  # armed, nothing to do: hover
                self.setpoint = (self.pos[0], self.pos[1], self.pos[2])
            else:
                self.vel = [0.0, 0.0, 0.0]
                self.acc = [0.0, 0.0, 0.0]
                return
        if self.setpoint is not None and self.armed:
            sx, sy, sz = self.setpoint
            dx, dy = sx - self.pos[0], sy - self.pos[1]
            dist = math.hypot(dx, dy)
            vmax = self.cruise_speed()
            if self.mode.behaviour == "guided" or self.mode.name == self.fl.hold_mode:
                vmax = self.speed_override or vmax
            vdes = min(vmax, math.sqrt(2 * acc_max * dist * 0.8), 1.5 * dist)
            vdx, vdy = (dx / dist * vdes, dy / dist * vdes) if dist > 1e-6 else (0.0, 0.0)
            if self.aim is not None:  # the direction from mission guidance, the speed as above
                hx, hy = self.aim[0] - self.pos[0], self.aim[1] - self.pos[1]
                heading = math.hypot(hx, hy)
                if heading > 1e-6:
                    vdx, vdy = hx / heading * vdes, hy / heading * vdes
            dz = sz - self.pos[2]
            if sz < 0:  # landing: descend to the ground
                vdz = -descent if self.pos[2] > LAND_ALT_LOW else -land_speed
            else:
                vdz = max(-descent, min(climb, 1.5 * dz))
            ax, ay = (vdx - self.vel[0]) / 0.5, (vdy - self.vel[1]) / 0.5
            a = math.hypot(ax, ay)
            if a > acc_max:
                ax, ay = ax / a * acc_max, ay / a * acc_max
            az = max(-3.0, min(3.0, (vdz - self.vel[2]) / 0.3))
            if self.airborne:  # gusts push the airframe; the controller fights back
                ax += 0.4 * self.gust[0]
                ay += 0.4 * self.gust[1]
            self.acc = [ax, ay, az]
            self.vel[0] += ax * dt
            self.vel[1] += ay * dt
            self.vel[2] += az * dt
            if not self.airborne and self.vel[2] <= 0:
                self.vel = [0.0, 0.0, 0.0]
        for i in range(3):
            self.pos[i] += self.vel[i] * dt
        if self.pos[2] <= 0.0:
            self.pos[2] = 0.0
            if self.vel[2] < 0:
                self.vel = [0.0, 0.0, 0.0]
        speed_xy = math.hypot(self.vel[0], self.vel[1])
        if self.roi is not None:
            self.yaw = math.atan2(self.roi[0] - self.pos[0], self.roi[1] - self.pos[1])
        elif speed_xy > 0.5:
            self.yaw = math.atan2(self.vel[0], self.vel[1])

    def _update_gust(self, dt: float) -> None:
        if self.gust_sigma <= 0:
            return
        tau = 3.0
        k = math.sqrt(2 * dt / tau) * self.gust_sigma
        for i in range(2):
            self.gust[i] += -self.gust[i] * dt / tau + k * self.rng_wind.gauss(0.0, 1.0)

    def _battery(self, dt: float) -> None:
        if self.cfg.battery_model == "px4-sitl":
            self._px4_sitl_battery(dt)
        if not self.armed:
            return
        air = math.hypot(self.vel[0] - self.wind[0] - self.gust[0],
                         self.vel[1] - self.wind[1] - self.gust[1])
        power = self.cfg.hover_power_w * (1 + 0.004 * air * air) + 20.0 * max(self.vel[2], 0.0)
        if not self.airborne:
            power *= 0.1
        self.battery_wh = max(0.0, self.battery_wh - power * dt / 3600.0)
        frac = self.battery_fraction
        warn = self.fl.battery_warning_fraction(self.param)
        if not self.battery_warned and frac < warn:
            self.battery_warned = True
            self.say(WARNING, f"Low battery: {frac * 100:.0f}% remaining")
        if not self.battery_failsafe and frac < self._battery_low_fraction() and self.airborne:
            self.battery_failsafe = True
            action = self.fl.battery_failsafe_action(self.param)
            self.record("battery_failsafe", remaining=round(frac, 3), action=action, **self.where())
            self.say(CRITICAL, "Battery failsafe: " + action)
            if action == "rtl":
                self.set_mode(self.fl.mode(self.fl.rtl_mode), "battery failsafe")
            elif action == "land":
                self.set_mode(self.fl.mode(self.fl.land_mode), "battery failsafe")

    def _px4_sitl_battery(self, dt: float) -> None:
        """PX4 SITL's battery_simulator (BatterySimulator.cpp): while armed the charge falls by
        dt / SIM_BAT_DRAIN, never below SIM_BAT_MIN_PCT; disarmed it is full again. Measured on PX4
        SITL with SIM_BAT_DRAIN 60: BATTERY_STATUS 100 % to 50 % in about 30 s after arming."""
        if not self.armed:
            self.sim_battery = 1.0
            return
        drain = max(self.param("SIM_BAT_DRAIN"), 1e-3)
        floor = min(max(self.param("SIM_BAT_MIN_PCT"), 0.0), 100.0) / 100.0
        self.sim_battery = max(floor, self.sim_battery - dt / drain)

    def _gps_noise(self, dt: float) -> None:
        sigma = self.cfg.gps_noise_m
        if sigma <= 0:
            return
        tau = 5.0  # Gauss-Markov: GPS error wanders slowly rather than jumping every fix
        k = math.sqrt(2 * dt / tau)
        for i, s in enumerate((sigma, sigma, 1.5 * sigma)):
            self.gps_err[i] += -self.gps_err[i] * dt / tau + k * s * self.rng_gps.gauss(0.0, 1.0)

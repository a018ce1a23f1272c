"""The simulated vehicle's mission executor: plans as they are uploaded and cleared, the geofence
they carry, PX4's mission check, and flying the mission item by item (guidance along each leg,
MISSION_CURRENT and MISSION_ITEM_REACHED as each autopilot numbers them). A part of
:class:`~umca.sitl_scripts.sim.vehicle.Vehicle`, which holds the state these methods use."""

from __future__ import annotations

import math

from . import missions as M
from .state import (
    CRITICAL,
    INFO,
    MS_ACTIVE,
    MS_COMPLETE,
    MS_NO_MISSION,
    MS_NOT_STARTED,
    WARNING,
    Active,
    FenceZone,
    Outgoing,
)


class MissionExecutor:
    """Mixin of :class:`Vehicle`: its plans and their execution."""

    def on_upload_begin(self, mission_type: int, count: int) -> None:
        self.store.begin_upload(mission_type, count)

    def on_upload_item(self, item: M.MissionItem) -> None:
        self.store.write_item(item)

    def on_upload_done(self, mission_type: int, items: list[M.MissionItem], marked: int) -> None:
        """A complete, accepted upload (both flavours end up holding exactly ``items``)."""
        old_id = self.store.opaque_id(mission_type)
        self.store.commit(mission_type, items)
        if mission_type == M.FENCE:
            self._build_fence()
        if mission_type != M.MISSION:
            return
        changed = old_id != self.store.opaque_id(mission_type)
        if not items:
            self._mission_cleared()
            return
        if self.fl.checks_mission:
            self._schedule_mission_check()
        if self.fl.atomic_upload:
            # swapped whole: the vehicle starts the new plan at the marked item (PX4 mavlink_mission.cpp)
            if not changed:
                return
            seq = marked if marked >= 0 else min(max(self.cur, 0), len(items) - 1)
            self.cur = seq
            self.jump_counts.clear()
            if self.mode.behaviour == "mission" and self.mission_state == MS_ACTIVE:
                self._begin_item(seq)
            else:
                self.active = None
                self.mission_state = MS_NOT_STARTED
            self._mission_current_changed(force=True)
        else:
            # ArduPilot: the running command carries on; the index now points into the new plan
            if self.mission_state in (MS_NO_MISSION,):
                self.mission_state = MS_NOT_STARTED
                self.cur = 1
            self._mission_current_changed(force=True)

    def on_upload_failed(self, mission_type: int) -> None:
        if mission_type == M.FENCE:
            self._build_fence()
        if mission_type == M.MISSION and not self.store.items(M.MISSION):
            self._mission_cleared()
        self._mission_current_changed(force=True)

    def clear(self, mission_type: int) -> int:
        if (self.fl.clear_denied_in_auto and mission_type in (M.MISSION, M.ALL)
                and self.mode.behaviour == "mission" and self.armed):
            self.say(WARNING, "Mission clear denied: in AUTO")
            return M.DENIED
        self.store.clear(mission_type)
        if mission_type in (M.FENCE, M.ALL):
            self._build_fence()
        if mission_type in (M.MISSION, M.ALL):
            self._mission_cleared()
        return M.ACCEPTED

    def _mission_cleared(self) -> None:
        self.cur = 1 if self.fl.home_is_item0 else 0
        self.active = None
        self.mission_state = MS_NO_MISSION
        if self.mode.behaviour == "mission" and self.airborne and self.fl.holds_by_mode_after_mission:
            self.set_mode(self.fl.mode(self.fl.hold_mode), "mission cleared")
        elif self.mode.behaviour == "mission" and self.airborne:
            self.setpoint = self._braking_point()
        self._mission_current_changed(force=True)

    def _build_fence(self) -> None:
        zones: list[FenceZone] = []
        items = self.store.items(M.FENCE)
        i = 0
        while i < len(items):
            it = items[i]
            if it.command in (M.FENCE_POLY_INCLUSION, M.FENCE_POLY_EXCLUSION):
                n = max(int(it.param1), 1)
                poly = [self.local_xy(v.lat, v.lon) for v in items[i:i + n]]
                if len(poly) >= 3:
                    kind = "exclusion" if it.command == M.FENCE_POLY_EXCLUSION else "inclusion"
                    zones.append(FenceZone(kind, polygon=poly))
                i += n
                continue
            if it.command in (M.FENCE_CIRCLE_INCLUSION, M.FENCE_CIRCLE_EXCLUSION):
                cx, cy = self.local_xy(it.lat, it.lon)
                kind = "exclusion" if it.command == M.FENCE_CIRCLE_EXCLUSION else "inclusion"
                zones.append(FenceZone(kind, circle=(cx, cy, it.param1)))
            i += 1
        self.fence = zones
        self.in_breach = False
        self.record("fence_loaded", zones=[
            {"kind": z.kind, "polygon": z.polygon, "circle": z.circle} for z in zones])

    def fence_enforced(self) -> bool:
        """A breach does something (more than a warning or a report)."""
        return self.fl.fence_action(self.param) not in ("none", "warn", "report")

    def _schedule_mission_check(self) -> None:
        """PX4 checks at once when it can (MissionBase::onMissionUpdate); --px4-mission-check makes
        it wait, as it does for a valid home and a loaded geofence."""
        if self.cfg.mission_check_s <= 0:
            self._run_mission_check()
            return
        self.mission_valid = False
        self.mission_check_at = self.t + self.cfg.mission_check_s
        self._mission_current_changed(force=True)

    def _run_mission_check(self) -> None:
        """PX4's MissionFeasibility, the checks a multicopter mission of ours can meet (their words
        from FeasibilityChecker.cpp); the mission is valid until a later upload or home change."""
        self.mission_check_at = None
        if not self.home_set:
            # canRunMissionFeasibility: no home yet, no check; setting the home checks it
            self.mission_valid = False
            self._mission_current_changed(force=True)
            return
        problem = self.mission_problem(self.store.items(M.MISSION))
        self.mission_valid = problem is None
        self.record("mission_check", valid=self.mission_valid, problem=problem)
        if problem is not None:
            self.say(CRITICAL, problem)
            if self.mode.behaviour == "mission" and self.airborne:
                # mission_base.cpp update_mission; measured on PX4 SITL: MISSION_CURRENT NO_MISSION and
                # the heartbeat in AUTO.LOITER right after an in-flight upload it refused.
                self.say(CRITICAL, "No valid mission available, loitering")
                self.set_mode(self.fl.mode(self.fl.hold_mode), "no valid mission")
        self._mission_current_changed(force=True)

    def mission_problem(self, plan: list[M.MissionItem]) -> str | None:
        found_position = False
        for item in plan:
            positional = item.command in M.POSITIONAL or item.command == M.NAV_TAKEOFF
            if item.command == M.NAV_TAKEOFF:
                if found_position:
                    return "Mission rejected: takeoff not first waypoint item"
                if item.frame in M.RELATIVE_FRAMES and item.z <= 0:
                    return "Mission rejected: Takeoff altitude below home altitude!"
            if positional and not found_position and item.frame != M.FRAME_MISSION:
                found_position = True
                x, y, _ = self.item_target(item)
                far = math.hypot(x - self.home_xyz[0], y - self.home_xyz[1])
                if far >= self.param("MIS_DIST_1WP") > 0:
                    return f"First waypoint far away from home: {int(far)}m. Correct mission loaded?"
        return None

    def _repeat_reached(self) -> None:
        """PX4 sends MISSION_ITEM_REACHED again, once a second, ``Flavour.reached_repeats`` times."""
        if self._reached_again is None or self.t < self._reached_again[2]:
            return
        seq, left, _ = self._reached_again
        self.outbox.append(Outgoing("item_reached", (seq,)))
        self._reached_again = (seq, left - 1, self.t + 1.0) if left > 1 else None

    def _mission_current_changed(self, force: bool = False) -> None:
        key = (self.cur, self.mission_state)
        if force or key != self._last_mission_current:
            self._last_mission_current = key
            self.outbox.append(Outgoing("mission_current"))
            self.record("mission_current", seq=self.cur, state=self.mission_state)

    def _start_mission(self) -> None:
        plan = self.store.items(M.MISSION)
        first = 1 if self.fl.home_is_item0 else 0
        if len(plan) <= first:
            return
        if self.mission_state == MS_COMPLETE or self.cur >= len(plan):
            self.cur = first
            self.jump_counts.clear()
        self.cur = max(self.cur, first)
        self.mission_state = MS_ACTIVE
        self._mission_current_changed()
        if not self.armed:
            self.active = None
            return
        self._begin_item(self.cur)

    def _begin_item(self, seq: int) -> None:
        """Make ``seq`` current; DO items run at once, a nav item becomes :attr:`active`.

        The leg to it starts at the nav item just reached (the autopilot goes on along the mission),
        else where the vehicle is: after a start, a new current item or an upload in flight both
        autopilots fly to the item from their position (PX4: the triplet's previous setpoint is
        invalid; ArduPilot AC_WPNav: the origin is the stopping point)."""
        origin, self._leg_origin = self._leg_origin, None
        plan = self.store.items(M.MISSION)
        for _ in range(len(plan) + 1):
            if seq >= len(plan):
                self._mission_complete()
                return
            self.cur = seq
            self._mission_current_changed()
            item = plan[seq]
            if item.command in M.NAV_COMMANDS:
                self._end_of_block()
                self.active = self._make_active(item)
                self.active.origin = origin or (self.pos[0], self.pos[1])
                if not self.airborne and item.command != M.NAV_TAKEOFF and \
                        self.fl.implicit_takeoff:
                    alt = max(self.param("MIS_TAKEOFF_ALT"), self.active.target[2])
                    self.active = Active(seq, M.NAV_TAKEOFF, (self.pos[0], self.pos[1], alt),
                                         implicit=True)
                return
            self._run_do_item(item)
            if item.command == M.DO_JUMP:
                target = int(item.param1)
                repeats = int(item.param2)
                done = self.jump_counts.get(seq, 0)
                if repeats < 0 or done < repeats:
                    self.jump_counts[seq] = done + 1
                    self._reached(item)
                    seq = target
                    continue
            self._reached(item)
            seq += 1
        self._mission_complete()

    def _run_do_item(self, item: M.MissionItem) -> None:
        p = (item.param1, item.param2, item.param3, item.param4, item.x, item.y, item.z)
        source = f"mission:{item.seq}"
        if item.command == M.DO_SET_ROI_LOCATION:
            x, y, z = self.item_target(item)
            self.set_roi(item.lat, item.lon, z)
        elif item.command == M.DO_SET_HOME:
            if item.param1 == 1 or (item.x == 0 and item.y == 0):
                self._set_home(self.pos[0], self.pos[1], 0.0)
            else:
                x, y, _ = self.item_target(item)
                self._set_home(x, y, 0.0)
        elif item.command == M.IMAGE_START_CAPTURE:
            self.image_start(item.param2, int(item.param3), source)
        elif item.command not in (M.DO_JUMP, M.CONDITION_DELAY, M.CONDITION_DISTANCE):
            self.do_command_effect(item.command, p, source)

    def _make_active(self, item: M.MissionItem) -> Active:
        c = item.command
        radius = self.acceptance_radius()
        hold = 0.0
        if c == M.NAV_WAYPOINT:
            hold = max(item.param1, 0.0)
            if item.param2 > 0:
                radius = item.param2
        elif c == M.NAV_LOITER_TIME:
            hold = max(item.param1, 0.0)
        elif c == M.NAV_LOITER_TURNS:
            r = abs(item.param3) or 10.0
            hold = abs(item.param1) * 2 * math.pi * r / max(self.cruise_speed(), 1.0)
        elif c == M.NAV_DELAY:
            hold = max(item.param1, 0.0)
        if c == M.NAV_TAKEOFF:
            tz = self.item_target(item)[2]
            target = (self.pos[0], self.pos[1], max(tz, 1.0))
        elif c in (M.NAV_RETURN_TO_LAUNCH,):
            return Active(item.seq, c, self.home_xyz, phase="climb")
        elif c == M.NAV_DELAY:
            target = (self.pos[0], self.pos[1], self.pos[2])
        elif c == M.NAV_LAND:
            x, y, _ = self.item_target(item)
            return Active(item.seq, c, (x, y, 0.0), phase="approach")
        else:
            target = self.item_target(item)
        return Active(item.seq, c, target, hold_s=hold, radius=radius)

    def _reached(self, item_or_seq) -> None:
        """An item is done: the trace records it (ground truth); MISSION_ITEM_REACHED goes out as the
        flavour numbers it (``Flavour.reached_numbering``): "nav" now, for navigation items only;
        "block" once the DO items after a navigation item have run, with the last one's number."""
        seq = item_or_seq if isinstance(item_or_seq, int) else item_or_seq.seq
        plan = self.store.items(M.MISSION)
        command = plan[seq].command if seq < len(plan) else None
        self.record("item_reached", seq=seq, command=command, **self.where())
        if self.fl.reached_numbering == "block":
            self._block_reached = seq
        elif command in M.NAV_COMMANDS or command is None:
            self._send_reached(seq)

    def _end_of_block(self) -> None:
        if self._block_reached is not None:
            self._send_reached(self._block_reached)
            self._block_reached = None

    def _send_reached(self, seq: int) -> None:
        self.outbox.append(Outgoing("item_reached", (seq,)))
        if self.fl.reached_repeats:
            self._reached_again = (seq, self.fl.reached_repeats, self.t + 1.0)

    def _mission_complete(self) -> None:
        self._end_of_block()
        plan = self.store.items(M.MISSION)
        self.active = None
        self.cur = max(len(plan) - 1, 0)
        self.mission_state = MS_COMPLETE
        self._mission_current_changed()
        self.record("mission_complete")
        self.say(INFO, self.fl.text("mission_finished"))
        if self.airborne:
            self.setpoint = self._braking_point()
            if self.fl.holds_by_mode_after_mission:
                self.set_mode(self.fl.mode(self.fl.hold_mode), "mission finished")

    def _update_mission(self) -> None:
        if self.mission_state != MS_ACTIVE or not self.armed or self.paused:
            return
        a = self.active
        if a is None:
            self._begin_item(self.cur)
            return
        if a.command == M.NAV_TAKEOFF:
            if not self.airborne and self.fl.auto_takeoff_waits_for_throttle and \
                    not int(self.param("AUTO_OPTIONS")) & 2:
                self.setpoint = None  # ArduPilot waits for the throttle: it sits
                return
            self.setpoint = a.target
            if self.pos[2] >= a.target[2] - 0.5:
                if a.implicit:
                    self.active = None
                    self._begin_item(a.seq)
                else:
                    self._item_done(a)
            return
        if a.command in (M.NAV_RETURN_TO_LAUNCH, M.NAV_LAND):
            if self._fly_return_or_land(a):
                self._item_done(a)
            return
        self.setpoint = a.target
        self.aim = self._crossing_point(a)
        if a.command == M.NAV_LOITER_UNLIM:
            return
        dxy = math.hypot(self.pos[0] - a.target[0], self.pos[1] - a.target[1])
        if a.arrived_at is None:
            if a.command == M.NAV_DELAY or (dxy <= a.radius and abs(self.pos[2] - a.target[2]) < 1.0):
                a.arrived_at = self.t
            else:
                return
        if self.t - a.arrived_at >= a.hold_s:
            self._item_done(a)

    def _crossing_point(self, a: Active) -> tuple[float, float] | None:
        """Where the vehicle heads on the leg to ``a`` (its speed still comes from the distance to
        the item): a point on the line from the leg's origin to the item, 5 m (or the acceptance
        radius) ahead, so that after a turn or a gust the vehicle comes back to the line it was
        planned on instead of pursuing the item from wherever it drifted to.

        PX4 (PositionSmoothing::_getCrossingPoint/_getL1Point, multicopter AUTO.MISSION) does this
        only while "turning": speed > 0.2 m/s, more than 10 degrees (cos 0.98) between the velocity
        and the direction to the item, outside its acceptance radius; else it aims at the item.
        ArduPilot (AC_WPNav's S-curve) moves its position target along the origin-destination line
        all the way: modelled as the same look-ahead point at all times.
        """
        if a.origin is None:
            return None
        px, py = self.pos[0], self.pos[1]
        tx, ty = a.target[0], a.target[1]
        to_x, to_y = tx - px, ty - py
        dist = math.hypot(to_x, to_y)
        if dist <= a.radius:
            return None
        if self.fl.aims_at_line_only_while_turning:
            speed = math.hypot(self.vel[0], self.vel[1])
            if speed <= 0.2 or (self.vel[0] * to_x + self.vel[1] * to_y) / (speed * dist) >= 0.98:
                return None
        ox, oy = a.origin
        length = math.hypot(tx - ox, ty - oy)
        if length < 1e-6:
            return None
        ux, uy = (tx - ox) / length, (ty - oy) / length
        along = (px - ox) * ux + (py - oy) * uy
        if along >= length:
            return None  # past the item: straight at it
        cx, cy = ox + ux * along, oy + uy * along
        crosstrack = math.hypot(cx - px, cy - py)
        l1 = max(a.radius, 5.0)
        ahead = math.sqrt(l1 * l1 - crosstrack * crosstrack) if l1 > crosstrack else 0.0
        return (cx + ux * ahead, cy + uy * ahead)

    def _item_done(self, a: Active) -> None:
        self._reached(a.seq)
        plan = self.store.items(M.MISSION)
        if self.fl.honours_autocontinue and a.seq < len(plan) and not plan[a.seq].autocontinue:
            self.active = Active(a.seq, M.NAV_LOITER_UNLIM, (self.pos[0], self.pos[1], self.pos[2]))
            return
        if a.command == M.NAV_LAND or (a.command == M.NAV_RETURN_TO_LAUNCH and not self.airborne):
            self.active = None
            self._mission_complete()
            return
        self.active = None
        self._leg_origin = (a.target[0], a.target[1])
        self._begin_item(a.seq + 1)

    def _fly_return_or_land(self, a: Active) -> bool:
        """Drive RTL (climb, return, descend) or LAND phases; True once landed."""
        if a.phase == "climb":
            if not self.airborne:
                return True
            alt = max(self.pos[2], self.rtl_altitude())
            self.setpoint = (self.pos[0], self.pos[1], alt)
            if self.pos[2] >= alt - 0.5:
                a.phase = "return"
                a.target = (self.home_xyz[0], self.home_xyz[1], alt)
        if a.phase == "return":
            self.setpoint = a.target
            if math.hypot(self.pos[0] - a.target[0], self.pos[1] - a.target[1]) < 1.0:
                a.phase = "descend"
        if a.phase == "approach":
            self.setpoint = (a.target[0], a.target[1], self.pos[2])
            if math.hypot(self.pos[0] - a.target[0], self.pos[1] - a.target[1]) < 1.0:
                a.phase = "descend"
        if a.phase == "descend":
            self.setpoint = (*(self.setpoint or self.pos)[0:2], -1.0)  # type: ignore[assignment]
            if not self.airborne:
                return True
        return False

# The goal/task domain of the decision-making module (paper Algorithm 1).
#
# A goal is achieved by the first of its tasks that applies and whose requirements hold; a task's
# preconditions are sub-goals (one per mission entry with `for_each`). A task that is a leaf of
# the tree carries the MAVLink commands it becomes (task planning, paper Algorithm 2).
#
# Adding a task kind = one task entry here (applies_to: {task: <kind>}) plus its commands.
# Command params: numbers, `nan`, or `$name` taken from the target (`$duration`, `$servo`,
# `$servo_pwm`). `at: target` puts the target's position into x/y (e.g. a region of interest);
# commands without `at` are non-positional (MAV_FRAME_MISSION).
#
# Requirements are checks the planner knows: reachable, home_reachable, has_camera,
# has_gripper, has_drop_servo, airborne, on_ground, done, pending (done/pending: the stop was
# already passed or serviced in this flight, when replanning), coverable (an area some of which
# lies outside every keep-out's margin). `for_each: area` is one sub-goal per survey, search or
# corridor; `for_each: pass` one per pass of the area the task is about (its coverage, planned
# before the tree). A pass's camera triggering is geometry, put in by trajectory generation.
version: 1
root: mission_accomplished

goals:
  mission_accomplished:
    description: every waypoint passed, every target serviced, every area covered, the vehicle home or landed
    tasks: [fly_mission]
  airborne:
    description: the vehicle at cruise altitude above its start
    tasks: [already_airborne, take_off]
  waypoint_passed:
    description: the route passes the waypoint
    tasks: [already_passed, pass_waypoint]
  target_serviced:
    description: the target's task is done
    tasks: [already_serviced, take_photo, record_video, inspect_target, release_gripper, release_servo]
  at_location:
    description: the vehicle over the stop, at cruise altitude
    tasks: [fly_to]
  area_covered:
    description: every pass of the area flown (survey and corridor with the camera triggering)
    tasks: [already_covered, cover_area]
  pass_flown:
    description: one straight pass of an area flown end to end
    tasks: [already_flown, fly_pass]
  mission_finished:
    description: the vehicle back home, or landed at the last stop
    tasks: [return_home, land_at_last_stop]

tasks:
  fly_mission:
    preconditions:
      - goal: airborne
      - goal: waypoint_passed
        for_each: waypoint
      - goal: target_serviced
        for_each: target
      - goal: area_covered
        for_each: area
      - goal: mission_finished

  already_airborne:
    requires: [airborne]
  take_off:
    requires: [on_ground]
    commands:
      - command: MAV_CMD_NAV_TAKEOFF
        params: [0, 0, 0, nan]

  already_passed:
    requires: [done]
  pass_waypoint:
    requires: [pending]
    preconditions:
      - goal: at_location

  already_serviced:
    requires: [done]

  take_photo:
    applies_to: {task: photo}
    requires: [pending, has_camera]
    preconditions:
      - goal: at_location
    commands:
      - command: MAV_CMD_IMAGE_START_CAPTURE
        params: [0, 0, 1, 0]

  record_video:
    applies_to: {task: video}
    requires: [pending, has_camera]
    preconditions:
      - goal: at_location
    commands:
      - command: MAV_CMD_VIDEO_START_CAPTURE
        params: [0, 0, 0, 0]
      - command: MAV_CMD_NAV_LOITER_TIME
        params: [$duration, 0, 0, 0]  # no NaN: ArduPilot refuses it here (AP_Mission::sanity_check_params)
        at: stop
      - command: MAV_CMD_VIDEO_STOP_CAPTURE
        params: [0, 0, 0, 0]

  inspect_target:
    applies_to: {task: inspect}
    requires: [pending, has_camera]
    preconditions:
      - goal: at_location
    commands:
      - command: MAV_CMD_DO_SET_ROI_LOCATION
        params: [0, 0, 0, 0]
        at: target
        altitude: 0
      - command: MAV_CMD_NAV_LOITER_TIME
        params: [$duration, 0, 0, 0]  # no NaN: ArduPilot refuses it here
        at: stop
      - command: MAV_CMD_DO_SET_ROI_NONE
        params: [0, 0, 0, 0]

  release_gripper:
    applies_to: {task: drop}
    requires: [pending, has_gripper]
    preconditions:
      - goal: at_location
    commands:
      - command: MAV_CMD_DO_GRIPPER
        params: [1, 0, 0, 0]   # gripper 1, release

  release_servo:
    applies_to: {task: drop}
    requires: [pending, has_drop_servo]
    preconditions:
      - goal: at_location
    commands:
      - command: MAV_CMD_DO_SET_SERVO
        params: [$servo, $servo_pwm, 0, 0]

  fly_to:
    requires: [reachable]

  already_covered:
    requires: [done]
  cover_area:
    requires: [pending, coverable, reachable]
    preconditions:
      - goal: pass_flown
        for_each: pass

  already_flown:
    requires: [done]
  fly_pass:
    requires: [pending]

  return_home:
    applies_to: {finish: return_home}
    requires: [home_reachable]
    commands:
      - command: MAV_CMD_NAV_RETURN_TO_LAUNCH
        params: [0, 0, 0, 0]

  land_at_last_stop:
    applies_to: {finish: land}
    commands:
      - command: MAV_CMD_NAV_LAND
        params: [0, 0, 0, nan]
        at: stop

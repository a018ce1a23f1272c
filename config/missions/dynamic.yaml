# Paper scenario "dynamic" (start state): 5-8 waypoints, 2-5 obstacles, 3-5 targets.
# In flight the demo injects a new target, a no-fly zone across the route and a priority change
# (see config/events/ and `umca demo`).
version: 1
name: dynamic-patrol
origin: {lat: 47.397742, lon: 8.545594, alt: 488.0}
home: [0, 0]
cruise_altitude: 30
cruise_speed: 10
safety_margin: 5
finish: return_home
waypoints:
  - {id: W1, at: [100, 0]}
  - {id: W2, at: [250, 50]}
  - {id: W3, at: [300, 200]}
  - {id: W4, at: [200, 300]}
  - {id: W5, at: [50, 250]}
targets:
  - {id: T1, at: [180, 120], task: photo}
  - {id: T2, at: [320, 120], task: photo}
  - {id: T3, at: [120, 260], task: inspect, duration: 5}
obstacles:
  - {id: O1, polygon: [[150, 20], [190, 20], [190, 60], [150, 60]]}
  - {id: O2, polygon: [[240, 230], [270, 230], [270, 270], [240, 270]], height: 50}
  - {id: O3, polygon: [[60, 140], [100, 140], [100, 180], [60, 180]]}

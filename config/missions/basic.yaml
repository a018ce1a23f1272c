# Paper scenario "basic": 3-5 waypoints, 2-4 targets, no obstacles.
version: 1
name: basic-survey
origin: {lat: 47.397742, lon: 8.545594, alt: 488.0}   # PX4 SITL's default home
home: [0, 0]
cruise_altitude: 30
cruise_speed: 8
safety_margin: 5
finish: return_home
waypoints:
  - {id: W1, at: [120, 40]}
  - {id: W2, at: [220, 160]}
  - {id: W3, at: [80, 260]}
  - {id: W4, at: [-60, 180]}
targets:
  - {id: T1, at: [180, 60], task: photo}
  - {id: T2, at: [150, 230], task: inspect, duration: 10}
  - {id: T3, at: [-20, 90], task: video, duration: 8}

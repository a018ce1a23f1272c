# Paper scenario "complex": 5-8 waypoints, 3-7 obstacles, 3-5 targets.
# Here 5 waypoints + 3 targets = 8 stops among 7 obstacles, plus one no-fly zone.
version: 1
name: complex-inspection
origin: {lat: 47.397742, lon: 8.545594, alt: 488.0}
home: [0, 0]
cruise_altitude: 25
cruise_speed: 8
safety_margin: 5
finish: return_home
vehicle: {max_speed: 15, max_altitude: 120, camera: true, gripper: true}
waypoints:
  - {id: W1, at: [60, 120]}
  - {id: W2, at: [200, 150]}
  - {id: W3, at: [320, 80]}
  - {id: W4, at: [330, 260]}
  - {id: W5, at: [150, 320]}
targets:
  - {id: T1, at: [130, 60], task: photo, priority: 2}
  - {id: T2, at: [260, 200], task: inspect, duration: 12, priority: 1}
  - {id: T3, at: [40, 260], task: drop, after: [W4]}
obstacles:
  - {id: O1, polygon: [[80, 70], [110, 70], [110, 100], [80, 100]], height: 40}
  - {id: O2, polygon: [[150, 100], [185, 100], [185, 135], [150, 135]]}
  - {id: O3, polygon: [[240, 90], [280, 90], [280, 130], [240, 130]], height: 35}
  - {id: O4, polygon: [[280, 160], [310, 160], [310, 230], [280, 230]], height: 60}
  - {id: O5, polygon: [[90, 170], [140, 170], [140, 210], [90, 210]], height: 30}
  - {id: O6, polygon: [[220, 270], [270, 270], [270, 300], [220, 300]]}
  - {id: O7, polygon: [[20, 180], [60, 180], [60, 215], [20, 215]], height: 10}   # low: flown over
no_fly_zones:
  - {id: Z1, polygon: [[180, 200], [230, 190], [235, 240], [190, 250]]}

# Fly a real PX4 SITL (SIH quadrotor, no simulator GUI) with virtual bearings.
# PX4 SIH starts at the local origin, on the ground: the companion streams, switches to
# OFFBOARD, arms, climbs to 2 m, yaws to alpha_1i and flies the paper's Case 1 layout
# shifted so that the start is the origin. See README "Flying PX4 SITL".
beacons:
  - {id: 1, north_m: 7.0, east_m: 1.0}
  - {id: 2, north_m: 12.0, east_m: 1.0}
  - {id: 3, north_m: 17.0, east_m: 1.0}
  - {id: 4, north_m: 22.0, east_m: 1.0}
  - {id: 5, north_m: 27.0, east_m: 1.0}
vehicle:
  start: {north_m: 0.0, east_m: 0.0, altitude_m: 2.0}
  speed_m_s: 1.0
guidance:
  fov_deg: 70
  initial_heading_deg: 20
mavlink:
  url: udpin:0.0.0.0:14540
  arm: true
  end_action: land
  connect_timeout_s: 30
sensor:
  source: virtual
sim:
  start_airborne: false

# Fly a real ArduPilot Copter SITL with virtual bearings (see README "Flying ArduPilot SITL").
# SITL starts on the ground at its home, the local origin: the companion asks for the
# telemetry it needs, switches to GUIDED, arms, takes off to 2 m with MAV_CMD_NAV_TAKEOFF,
# yaws to alpha_1i and flies the paper's Case 1 layout shifted so that the start is the
# origin, then lands. SITL's first MAVLink port (SERIAL0) is TCP 5760; under sim_vehicle.py
# MAVProxy holds it: use --connect tcp:127.0.0.1:5762 (SERIAL1) then.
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
  url: tcp:127.0.0.1:5760
  arm: true
  end_action: land
  connect_timeout_s: 30
sensor:
  source: virtual
sim:
  autopilot: ardupilot
  start_airborne: false

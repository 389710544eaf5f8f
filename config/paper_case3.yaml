# Suresh & Ratnoo 2020, Section V, Case 3: beacon B3 has failed; the vehicle goes from B2
# straight to B4 (alpha_1i = 20 deg). The failure is the simulator's (sim.failed_beacons).
beacons:
  - {id: 1, north_m: 7.0, east_m: 0.0}
  - {id: 2, north_m: 12.0, east_m: 0.0}
  - {id: 3, north_m: 17.0, east_m: 0.0}
  - {id: 4, north_m: 22.0, east_m: 0.0}
  - {id: 5, north_m: 27.0, east_m: 0.0}
vehicle:
  start: {north_m: 0.0, east_m: -1.0, altitude_m: 2.0}
  speed_m_s: 2.0
guidance:
  fov_deg: 70
  initial_heading_deg: 20
sim:
  failed_beacons: [3]

# gcs serve --config configs/gcs.yaml: the ground station for configs/fleets/paper4.yaml (or PX4 SITL):
# PX4 instance i sends its API link to UDP 14540 + i, so the station listens there.
# Other links: udpout:HOST:PORT (send first), tcp:HOST:PORT (connect; reconnects when dropped),
# serial:/dev/ttyUSB0:57600 (a telemetry radio or a flight controller's USB port, raw 8N1).
# MAVLink 2 signing (sim-bridge's signing_key; PX4's MAV_SIGN_CFG): signing_key: <64 hex digits, base64 or a
# passphrase> or signing_key_file: PATH here for every link, or per link: - {url: udpin:..., signing_key_file: PATH}
# A link's vehicles' addresses, pinned before anyone is heard (else at first contact): vehicles: {1: 127.0.0.1:14580}
links:
  - udpin:127.0.0.1:14540
  - udpin:127.0.0.1:14541
  - udpin:127.0.0.1:14542
  - udpin:127.0.0.1:14543
# QGroundControl alongside: every vehicle's MAVLink from every link, as it arrived (signed frames stay signed), to
# udpout:HOST:PORT (QGC listens on UDP 14550). Read-only: what QGC sends is dropped and counted (GET /api/v1/forwards)
# unless allow_commands: true, then it goes to the vehicle it names (give QGC a system ID other than 255, the station's)
# forward:
#   - udpout:127.0.0.1:14550
#   - {url: udpout:192.168.1.20:14550, allow_commands: true}
api: {host: 127.0.0.1, port: 8600}  # any other host needs GCS_API_TOKEN (16+ characters); more fields: docs/api.md
database: runs/gcs.sqlite
runs: runs  # one folder per mission: flight.tlog and result.json
mission:  # gcs/mission/settings.py explains every field
  setpoint_rate: 50  # Hz
  takeoff_altitude: 3.0
  lost_timeout: 3.0  # s without a heartbeat; on lossy links raise it (at 10 % loss, 3 s misfires 0.1 % a second)
  max_link_loss: 0.2  # preflight refuses while a vehicle's link loses more of its messages (over the last 10 s)
  # min_vehicles: 12  # fly on with this many after others are lost or released, the rest closing up (unset: all)
  formation_limit: 5.0
  battery_reserve_pct: 15.0  # % left on landing; a vehicle down to its way home plus this leaves for home

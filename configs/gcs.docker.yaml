# gcs serve in the container (the Dockerfile's default): as configs/gcs.yaml, but listening on every
# interface, since vehicles and operators reach the container through its published ports
# (docker run -e GCS_API_TOKEN=... -p 8600:8600 -p 14540-14543:14540-14543/udp formation-gcs).
links:
  - udpin:0.0.0.0:14540
  - udpin:0.0.0.0:14541
  - udpin:0.0.0.0:14542
  - udpin:0.0.0.0:14543
api: {host: 0.0.0.0, port: 8600}  # needs GCS_API_TOKEN: gcs serve refuses to start without it
database: runs/gcs.sqlite
runs: runs
mission:
  setpoint_rate: 50
  takeoff_altitude: 3.0
  lost_timeout: 3.0
  formation_limit: 5.0

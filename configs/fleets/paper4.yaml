# The paper's four vehicles (types A B A B) as PX4-like MAVLink vehicles.
# sim-bridge run configs/fleets/paper4.yaml: vehicle i (sysid i + 1) sends to 127.0.0.1:14540 + i,
# as PX4 SITL instance i does. The scenario gives the geodetic origin, the obstacles (collisions
# are reported) and the formation: each vehicle spawns, landed, at leader start + its offset,
# and that spawn point is its home and its local NED origin.
name: paper4
scenario: ../scenarios/paper.yaml
base_port: 14540
prearm_delay: 5.0

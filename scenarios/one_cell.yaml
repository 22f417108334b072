# The smallest complete factory: one processing cell with two spots, one
# shelf, one charger and one robot on a 12 x 10 m floor.  Used by tests and
# for quick runs.  Poses are [x, y, yaw_deg], world frame, origin at the
# floor's lower-left corner.  docs/scenario.md explains every key.
name: one_cell
seed: 1
duration: 60.0
time_step: 0.05
controller: scripted

floor:
  size: [12.0, 10.0]
  wall_height: 2.0
  wall_thickness: 0.2

cells:
  - name: cell_a
    polygon: [[0.0, 0.0], [4.0, 0.0], [4.0, 3.0], [0.0, 3.0]]
    height: 1.5
    spots:
      # Table centres 0.25 m inside the cell edge; yaw points out to the robot.
      - {name: a_in, tag: 1, pose: [2.0, 2.75, 90.0], role: both, height: 0.5}
      - {name: a_out, tag: 2, pose: [3.75, 1.5, 0.0], role: both, height: 0.5}

warehouse:
  shelves:
    # Back against the north wall, open face to the south.
    - name: shelf_1
      pose: [8.0, 9.75, -90.0]
      length: 4.0
      depth: 0.5
      levels: [0.12, 0.39, 0.66]
      slots_per_level: 3
      first_tag: 10

chargers:
  - {name: charger_1, tag: 30, pose: [11.0, 5.0, 0.0], power_w: 320.0}

packages:
  - {tag: 200, contents: gearbox, location: a_in, destination: shelf_1.L1S1}
  - {tag: 201, contents: bearings, location: shelf_1.L0S0, destination: a_out}

robots:
  - name: troca_1
    tag: 40
    pose: [6.0, 5.0, 0.0]
    slots: 4
    battery: {capacity_wh: 960.0, initial: 0.8, idle_power_w: 60.0, arm_power_w: 150.0}
    controller: ""

output:
  replay_fps: 4.0
  log_rate_hz: 5.0
  metrics_rate_hz: 10.0

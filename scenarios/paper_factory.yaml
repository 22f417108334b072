# The factory of the TROCA paper (section 3): processing cells along the south
# and west walls, a warehouse of two shelf rows in the north-east, chargers on
# three walls and open space between them, on a 40 x 25 m floor.
#
#   y=25 +--------+-------------------------------------------------+
#        | cell_d |        [shelf_n1] [shelf_n2] [shelf_n3]   (wall)  |
#        |shipping|               aisle 4.5 m between faces          |
#   y=20 +--------+        [shelf_s1] [shelf_s2] [shelf_s3]          |
#        |                                                           |
#        |charger_w                 open space               charger_e
#        |                                                           |
#   y=5  +--------+         +--------+                 +--------+    |
#        | cell_a | charger_s| cell_b |                 | cell_c |    |
#   y=0  +--------+---------+--------+-----------------+--------+----+
#        x=0      6         17       23                34       40
#
# Spot tables sit 0.25 m inside their cell's edge, so the serving robot stands
# in open space.  Tags: spots 1-8, chargers 20-22, robots 30-32, shelf slots
# 100-158, packages 200-213 (all < 250, DICT_4X4_250 holds them).
name: paper_factory
seed: 7
duration: 180.0
time_step: 0.05
controller: troca

floor:
  size: [40.0, 25.0]
  wall_height: 2.0
  wall_thickness: 0.2

cells:
  - name: cell_a            # receiving
    polygon: [[0.0, 0.0], [6.0, 0.0], [6.0, 5.0], [0.0, 5.0]]
    height: 1.5
    spots:
      - {name: a_out, tag: 1, pose: [3.0, 4.75, 90.0], role: pickup, height: 0.5}
      - {name: a_side, tag: 2, pose: [5.75, 2.5, 0.0], role: both, height: 0.5}
  - name: cell_b            # machining
    polygon: [[17.0, 0.0], [23.0, 0.0], [23.0, 5.0], [17.0, 5.0]]
    height: 1.8
    spots:
      - {name: b_in, tag: 3, pose: [18.5, 4.75, 90.0], role: delivery, height: 0.5}
      - {name: b_out, tag: 4, pose: [21.5, 4.75, 90.0], role: pickup, height: 0.5}
  - name: cell_c            # assembly
    polygon: [[34.0, 0.0], [40.0, 0.0], [40.0, 5.0], [34.0, 5.0]]
    height: 1.5
    spots:
      - {name: c_in, tag: 5, pose: [37.0, 4.75, 90.0], role: delivery, height: 0.6}
      - {name: c_out, tag: 6, pose: [34.25, 2.5, 180.0], role: pickup, height: 0.6}
  - name: cell_d            # shipping
    polygon: [[0.0, 20.0], [6.0, 20.0], [6.0, 25.0], [0.0, 25.0]]
    height: 1.5
    spots:
      - {name: d_in, tag: 7, pose: [3.0, 20.25, -90.0], role: delivery, height: 0.5}
      - {name: d_side, tag: 8, pose: [5.75, 22.5, 0.0], role: both, height: 0.5}

warehouse:
  shelves:
    # North row: backs on the north wall, faces south into the aisle.
    - {name: shelf_n1, pose: [20.0, 24.75, -90.0], length: 4.0, depth: 0.5,
       levels: [0.12, 0.39, 0.66], slots_per_level: 3, first_tag: 100}
    - {name: shelf_n2, pose: [25.0, 24.75, -90.0], length: 4.0, depth: 0.5,
       levels: [0.12, 0.39, 0.66], slots_per_level: 3, first_tag: 110}
    - {name: shelf_n3, pose: [30.0, 24.75, -90.0], length: 4.0, depth: 0.5,
       levels: [0.12, 0.39, 0.66], slots_per_level: 3, first_tag: 120}
    # South row: faces north into the same aisle (faces 4.5 m apart).
    - {name: shelf_s1, pose: [20.0, 19.75, 90.0], length: 4.0, depth: 0.5,
       levels: [0.12, 0.39, 0.66], slots_per_level: 3, first_tag: 130}
    - {name: shelf_s2, pose: [25.0, 19.75, 90.0], length: 4.0, depth: 0.5,
       levels: [0.12, 0.39, 0.66], slots_per_level: 3, first_tag: 140}
    - {name: shelf_s3, pose: [30.0, 19.75, 90.0], length: 4.0, depth: 0.5,
       levels: [0.12, 0.39, 0.66], slots_per_level: 3, first_tag: 150}

chargers:
  # Dock poses: the robot faces the wall; the station stands between them.
  - {name: charger_w, tag: 20, pose: [1.0, 12.5, 180.0], power_w: 320.0}
  - {name: charger_e, tag: 21, pose: [39.0, 12.5, 0.0], power_w: 320.0}
  - {name: charger_s, tag: 22, pose: [11.5, 1.0, -90.0], power_w: 320.0}

packages:
  # At cell spots.
  - {tag: 200, contents: raw steel bars, location: a_out, destination: shelf_n1.L0S0}
  - {tag: 201, contents: aluminium billets, location: a_side, destination: b_in}
  - {tag: 202, contents: machined flanges, location: b_out, destination: c_in}
  - {tag: 203, contents: gearbox assembly, location: c_out, destination: shelf_s2.L1S1}
  - {tag: 204, contents: returned pallets, location: d_side, destination: shelf_n3.L2S2}
  # On shelves.
  - {tag: 205, contents: finished pumps, location: shelf_n1.L1S0, destination: d_in}
  - {tag: 206, contents: bearings, location: shelf_n1.L2S2, destination: shelf_s1.L0S0}
  - {tag: 207, contents: fasteners, location: shelf_n2.L0S1, destination: shelf_s3.L2S0}
  - {tag: 208, contents: gaskets, location: shelf_n2.L1S2, destination: shelf_n3.L0S1}
  - {tag: 209, contents: motor housings, location: shelf_n3.L1S1, destination: shelf_s1.L2S2}
  - {tag: 210, contents: shafts, location: shelf_s1.L1S1, destination: shelf_n2.L2S0}
  - {tag: 211, contents: seals, location: shelf_s2.L0S0, destination: shelf_s3.L1S2}
  - {tag: 212, contents: control boards, location: shelf_s2.L2S2, destination: shelf_n1.L2S0}
  - {tag: 213, contents: cable harnesses, location: shelf_s3.L0S1, destination: shelf_n2.L1S0}

robots:
  - name: troca_1
    tag: 30
    pose: [10.0, 10.0, 0.0]
    battery: {initial: 0.9}
  - name: troca_2
    tag: 31
    pose: [12.0, 14.0, 90.0]
    battery: {initial: 0.6}
  - name: troca_3
    tag: 32
    pose: [28.0, 11.0, 180.0]
    battery: {initial: 0.35}

# The people on the floor: one operator per cell and a supervisor, each with a
# phone that logs in to the General Manager (passwords are derived from the seed;
# none are stored here).  Three of them walk the open space and now and then
# take a package off a shelf or move it to another slot.
operators:
  - {user: ana, role: operator, contact: "ext. 101", cell: cell_a}
  - {user: ben, role: operator, contact: "ext. 102", cell: cell_b}
  - {user: cat, role: operator, contact: "ext. 103", cell: cell_c}
  - {user: dan, role: operator, contact: "ext. 104", cell: cell_d}
  - {user: sue, role: supervisor, contact: "ext. 100"}

humans:
  count: 3
  speed: 1.2
  perturbations_per_hour: 6.0

# New packages come in at the cells' pickup spots, a Poisson stream of 30 an
# hour, half of them bound for the warehouse.
demand:
  pattern: poisson
  rate_per_hour: 30.0
  to_shelf_fraction: 0.5
  pool: 30
  first_tag: 214

network:
  latency_s: 0.05
  loss: 0.0

output:
  replay_fps: 4.0
  log_rate_hz: 5.0
  metrics_rate_hz: 10.0

# The paper's "challenging" scene (SCOUT, Numerical Evaluation): a two-level shelf with 10 objects and a container
# holding a lamp (13 ground-truth objects counting the shelf and the container). The cereal box and the canister
# are turned 90 degrees; the clock stands 8 cm behind a mug (only its top shows); the stapler lies behind a mug with
# both ends out; the small toy sits right behind the can (hidden from the front). Schema: docs/sim.md.
name: challenging
description: two-level shelf, 10 objects, tray with a lamp; rotations and occlusions
room: {size_m: [5.0, 4.0], wall_height_m: 2.0, wall_thickness_m: 0.1}
camera: {width: 640, height: 480, fov_y_deg: 50.0, height_m: 0.95, pitch_deg: 12.0, near_m: 0.05, far_m: 8.0,
         max_range_m: 3.5}
robot: {footprint_radius_m: 0.25, start: {x_m: 0.0, y_m: -0.6, yaw_deg: 90.0}}
relations: {on_tolerance_m: 0.02}   # next-to: the paper's rule (no third object between)
furniture:
  - {name: shelf, kind: shelf, label: shelf, position_m: [0.0, 1.75], yaw_deg: -90,
     params: {width_m: 1.3, depth_m: 0.4, levels_m: [0.40, 0.80]}}
  - {name: tray, kind: tray, label: container, position_m: [1.0, 1.62], yaw_deg: -90}
objects:
  # top board (level 1, z = 0.80)
  - {name: cereal_box, kind: cereal_box, label: cereal box, support: shelf, level: 1, offset_m: [-0.48, 0.02], yaw_deg: 90}
  - {name: mug_red, kind: mug, label: mug, support: shelf, level: 1, offset_m: [-0.20, 0.10], params: {color: [185, 35, 35]}}
  - {name: clock, kind: clock, label: clock, support: shelf, level: 1, offset_m: [-0.20, -0.045]}
  - {name: can, kind: can, label: can, support: shelf, level: 1, offset_m: [0.10, 0.10]}
  - {name: toy, kind: teddy, label: toy, support: shelf, level: 1, offset_m: [0.10, 0.042]}
  - {name: canister, kind: canister, label: canister, support: shelf, level: 1, offset_m: [0.42, 0.02], yaw_deg: 90}
  # lower board (level 0, z = 0.40)
  - {name: book, kind: book, label: book, support: shelf, level: 0, offset_m: [-0.42, 0.05]}
  - {name: mug_blue, kind: mug, label: mug, support: shelf, level: 0, offset_m: [-0.05, 0.10]}
  - {name: stapler, kind: stapler, label: stapler, support: shelf, level: 0, offset_m: [-0.05, 0.025]}
  - {name: bottle, kind: bottle, label: bottle, support: shelf, level: 0, offset_m: [0.35, 0.05]}
  # the container on the floor
  - {name: lamp, kind: lamp, label: lamp, support: tray, level: 0, offset_m: [0.0, 0.0]}
vocabulary: [shelf, container, cereal box, canister, clock, mug, stapler, toy, can, book, bottle, lamp,
             bowl, keyboard, potted plant, remote control, scissors, laptop, vase, banana]

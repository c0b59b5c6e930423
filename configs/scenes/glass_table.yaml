# A glass sphere (index 1.5) on a diffuse table under a small square light: the
# caustic under the sphere is a light -> glass -> glass -> table -> eye path
# (L S S D E), which path tracing finds only by hitting the small light through
# the sphere, and the table seen through the sphere is E S S D ... L, which light
# tracing cannot reach. The scene of the course's Fig. 7 for the mutations.
camera:
  position: [0.0, 1.1, 3.0]
  target: [0.0, 0.25, 0.0]
  up: [0.0, 1.0, 0.0]
  fov: 40.0
  resolution: [128, 128]
render:
  max_depth: 8
  rr_depth: 5
materials:
  table: {type: diffuse, reflectance: [0.7, 0.62, 0.5]}
  wall: {type: diffuse, reflectance: [0.6, 0.6, 0.6]}
  black: {type: diffuse, reflectance: 0.0}
  glass: {type: dielectric, ior: 1.5}
shapes:
  # the table top at y = 0, facing up, and a wall behind it
  - {name: table, type: rectangle, material: table,
     to_world: [{rotate: {axis: [1, 0, 0], angle: -90}}, {scale: [2.0, 1.5, 1]}]}
  - {name: wall, type: rectangle, material: wall,
     to_world: [{translate: [0, 1.5, -1.5]}, {scale: [2.0, 1.5, 1]}]}
  - {name: glass_sphere, type: sphere, center: [0.0, 0.35, 0.0], radius: 0.35, material: glass}
  # a small square light (0.1 x 0.1) above and to the side, facing down
  - name: light
    type: rectangle
    material: black
    emission: [400.0, 380.0, 340.0]
    to_world: [{translate: [0.6, 2.0, 0.4]}, {rotate: {axis: [1, 0, 0], angle: 90}},
               {scale: [0.05, 0.05, 1]}]

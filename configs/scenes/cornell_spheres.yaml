# The Cornell box with a glass sphere (index 1.5) and a mirror sphere in place of
# the boxes: caustics under the glass, the room reflected in the mirror.
camera:
  position: [0.0, 0.0, 3.9]
  target: [0.0, 0.0, 0.0]
  up: [0.0, 1.0, 0.0]
  fov: 39.3077
  resolution: [128, 128]
render:
  max_depth: 8
  rr_depth: 5
materials:
  white: {type: diffuse, reflectance: [0.885809, 0.698859, 0.666422]}
  green: {type: diffuse, reflectance: [0.105421, 0.37798, 0.076425]}
  red:   {type: diffuse, reflectance: [0.570068, 0.0430135, 0.0443706]}
  glass: {type: dielectric, ior: 1.5}
  mirror: {type: mirror, reflectance: [0.95, 0.95, 0.95]}
shapes:
  - name: light
    type: rectangle
    to_world: [{translate: [0.0, 0.99, 0.01]}, {rotate: {axis: [1, 0, 0], angle: 90}},
               {scale: [0.23, 0.19, 0.19]}]
    material: white
    emission: [18.387, 13.9873, 6.75357]
  - {name: floor, type: rectangle, material: white,
     to_world: [{translate: [0, -1, 0]}, {rotate: {axis: [1, 0, 0], angle: -90}}]}
  - {name: ceiling, type: rectangle, material: white,
     to_world: [{translate: [0, 1, 0]}, {rotate: {axis: [1, 0, 0], angle: 90}}]}
  - {name: back, type: rectangle, material: white, to_world: [{translate: [0, 0, -1]}]}
  - {name: green_wall, type: rectangle, material: green,
     to_world: [{translate: [1, 0, 0]}, {rotate: {axis: [0, 1, 0], angle: -90}}]}
  - {name: red_wall, type: rectangle, material: red,
     to_world: [{translate: [-1, 0, 0]}, {rotate: {axis: [0, 1, 0], angle: 90}}]}
  - {name: glass_sphere, type: sphere, center: [0.4, -0.65, 0.3], radius: 0.35, material: glass}
  - {name: mirror_sphere, type: sphere, center: [-0.4, -0.6, -0.35], radius: 0.4, material: mirror}

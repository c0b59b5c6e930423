# The Cornell box in Mitsuba 3's layout (mitsuba.cornell_box()): a [-1, 1]^3 room,
# red wall at x = -1, green wall at x = +1, a rectangular light under the ceiling.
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
  - {name: small_box, type: cube, material: white,
     to_world: [{translate: [0.335, -0.7, 0.38]}, {rotate: {axis: [0, 1, 0], angle: -17}},
                {scale: 0.3}]}
  - {name: large_box, type: cube, material: white,
     to_world: [{translate: [-0.33, -0.4, -0.28]}, {rotate: {axis: [0, 1, 0], angle: 18.25}},
                {scale: [0.3, 0.61, 0.3]}]}

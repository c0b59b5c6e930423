# The swimming pool: a wavy water surface (a flat rectangle with perturbed
# normals, index 1.33) over a diffuse tiled floor, lit by a small sun; the deck
# around it is lit directly. Every
# light path reaching the eye through the water after the floor is a caustic
# path (sun -> water -> floor -> water -> eye): next-event estimation is
# blocked by the water and BSDF sampling must hit a 0.5-degree sun.
camera:
  position: [0.0, 1.6, 3.2]
  target: [0.0, -0.6, 0.0]
  up: [0.0, 1.0, 0.0]
  fov: 50.0
  resolution: [128, 128]
render:
  max_depth: 8
  rr_depth: 5
materials:
  tiles: {type: diffuse, reflectance: [0.55, 0.75, 0.8]}
  wall: {type: diffuse, reflectance: [0.7, 0.7, 0.65]}
  deck: {type: diffuse, reflectance: [0.6, 0.55, 0.45]}
  metal: {type: roughconductor, alpha: 0.25, eta: [0.2, 0.92, 1.1], k: [3.9, 2.45, 2.14]}
  water:
    type: dielectric
    ior: 1.33
    normal_waves:
      - {amplitude: 0.012, wavelength: 0.35, direction: [1.0, 0.0, 0.3], phase: 0.0}
      - {amplitude: 0.008, wavelength: 0.23, direction: [-0.4, 0.0, 1.0], phase: 1.3}
      - {amplitude: 0.005, wavelength: 0.13, direction: [0.7, 0.0, -0.7], phase: 2.1}
shapes:
  # the water surface at y = 0, facing up
  - {name: water, type: rectangle, material: water,
     to_world: [{rotate: {axis: [1, 0, 0], angle: -90}}, {scale: [1.5, 1.5, 1]}]}
  # the pool: floor at y = -1 and four inner walls, all facing inwards
  - {name: floor, type: rectangle, material: tiles,
     to_world: [{translate: [0, -1, 0]}, {rotate: {axis: [1, 0, 0], angle: -90}}, {scale: [1.5, 1.5, 1]}]}
  - {name: wall_back, type: rectangle, material: wall,
     to_world: [{translate: [0, -0.5, -1.5]}, {scale: [1.5, 0.5, 1]}]}
  - {name: wall_left, type: rectangle, material: wall,
     to_world: [{translate: [-1.5, -0.5, 0]}, {rotate: {axis: [0, 1, 0], angle: 90}}, {scale: [1.5, 0.5, 1]}]}
  - {name: wall_right, type: rectangle, material: wall,
     to_world: [{translate: [1.5, -0.5, 0]}, {rotate: {axis: [0, 1, 0], angle: -90}}, {scale: [1.5, 0.5, 1]}]}
  - {name: wall_front, type: rectangle, material: wall,
     to_world: [{translate: [0, -0.5, 1.5]}, {rotate: {axis: [0, 1, 0], angle: 180}}, {scale: [1.5, 0.5, 1]}]}
  # the deck around the pool at y = 0, facing up (lit directly: NEE works there)
  - {name: deck_front, type: rectangle, material: deck, origin: [-4, 0, 1.5], edge1: [0, 0, 2.5], edge2: [8, 0, 0]}
  - {name: deck_back, type: rectangle, material: deck, origin: [-4, 0, -4], edge1: [0, 0, 2.5], edge2: [8, 0, 0]}
  - {name: deck_left, type: rectangle, material: deck, origin: [-4, 0, -1.5], edge1: [0, 0, 3], edge2: [2.5, 0, 0]}
  - {name: deck_right, type: rectangle, material: deck, origin: [1.5, 0, -1.5], edge1: [0, 0, 3], edge2: [2.5, 0, 0]}
  # a brushed-metal ladder rail (two triangles) on the back wall, for a glossy path
  - {name: rail, type: mesh, material: metal,
     vertices: [[-0.3, -0.9, -1.45], [0.3, -0.9, -1.45], [0.3, 0.3, -1.45], [-0.3, 0.3, -1.45]],
     faces: [[0, 1, 2], [0, 2, 3]]}
lights:
  - {type: sun, direction: [-0.25, -1.0, -0.35], irradiance: [3.0, 2.9, 2.7], angular_diameter: 0.53}

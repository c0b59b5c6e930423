"""Scenes shared by the primary-sample-space rendering tests."""

from diffusion_course.render.loader import scene_from_dict


def dark_scene():
    """A floor under a light facing up, the camera below the light's plane: b = 0."""
    return scene_from_dict({
        "camera": {"position": [0, 0.5, 3], "target": [0, 0, 0], "fov": 40, "resolution": [8, 8]},
        "materials": {"white": {"type": "diffuse", "reflectance": 0.8}},
        "shapes": [
            {"type": "rectangle", "material": "white",
             "to_world": [{"rotate": {"axis": [1, 0, 0], "angle": -90}}, {"scale": 4}]},
            {"type": "rectangle", "material": "white", "emission": 5.0,          # faces up (+y)
             "origin": [-0.3, 1.0, 0.3], "edge1": [0.6, 0, 0], "edge2": [0, 0, -0.6]}],
        "render": {"max_depth": 4}})

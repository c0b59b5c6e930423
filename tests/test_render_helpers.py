"""Shared scenes with closed-form answers and Monte Carlo statistics for the renderer tests
(no tests of its own: a helper module named to sit with the renderer's test files)."""

import math

import torch

from diffusion_course.render.film import get_integrator
from diffusion_course.render.loader import scene_from_dict


def furnace_scene(albedo=0.5, radiance=1.0, max_depth=40, rr_depth=3, material=None, res=8):
    """A closed, inward-facing emitting sphere of albedo ``albedo`` around the camera."""
    mat = material or {"type": "diffuse", "reflectance": albedo}
    return scene_from_dict({
        "camera": {"position": [0.1, -0.2, 0.05], "target": [1, 0.3, 0.2], "fov": 70, "resolution": [res, res]},
        "materials": {"m": mat},
        "shapes": [{"type": "sphere", "center": [0, 0, 0], "radius": 1.0, "material": "m",
                    "flip": True, "emission": radiance}],
        "render": {"max_depth": max_depth, "rr_depth": rr_depth}})


# The form-factor scene: a white floor y = 0 under a downward rectangle light
# x in [-0.1, 0.5], z in [-0.1, 0.3] at height 1 (the light's back faces the camera's side).
LIGHT_BOX = (-0.1, 0.5, -0.1, 0.3, 1.0)


def form_factor_scene(albedo=0.5, radiance=2.0, res=8, fov=20.0, dtype=torch.float32):
    x0, x1, z0, z1, h = LIGHT_BOX
    return scene_from_dict({
        "camera": {"position": [0.0, 2.5, 3.0], "target": [0.2, 0.0, 0.1], "fov": fov,
                   "resolution": [res, res]},
        "materials": {"white": {"type": "diffuse", "reflectance": albedo},
                      "black": {"type": "diffuse", "reflectance": 0.0}},
        "shapes": [
            {"type": "rectangle", "material": "white",
             "to_world": [{"rotate": {"axis": [1, 0, 0], "angle": -90}}, {"scale": 4}]},
            {"type": "rectangle", "material": "black", "emission": radiance,
             "origin": [x0, h, z0], "edge1": [x1 - x0, 0, 0], "edge2": [0, 0, z1 - z0]}],
        "render": {"max_depth": 2}}, dtype=dtype)


def _corner(a, b, h):
    """Form factor from a point to an axis-aligned parallel rectangle [0, a] x [0, b] at
    height h, with the point under the corner (signed a, b: the standard closed form)."""
    A, B = a / h, b / h
    sa, sb = torch.sqrt(1 + A * A), torch.sqrt(1 + B * B)
    return (A / sa * torch.atan(B / sa) + B / sb * torch.atan(A / sb)) / (2 * math.pi)


def form_factor_irradiance(x, z, radiance=2.0):
    """Irradiance ``E = pi L F`` at floor points ``(x, z)`` (tensors), by superposition of corners."""
    x0, x1, z0, z1, h = LIGHT_BOX
    f = (_corner(x1 - x, z1 - z, h) - _corner(x0 - x, z1 - z, h)
         - _corner(x1 - x, z0 - z, h) + _corner(x0 - x, z0 - z, h))
    return math.pi * radiance * f


def path_totals(scene, name, n, seed, features=None):
    """Per-path totals ``(n, 3)`` (the sum of a path's splats) and its splats, for ``n`` uniform ``u``."""
    integ = get_integrator(name)
    g = torch.Generator().manual_seed(seed)
    u = torch.rand(n, integ.dimension(scene), generator=g)
    film, value, path = integ.trace(scene, u, features=features)
    totals = torch.zeros(n, 3, dtype=torch.float64).index_add_(0, path, value.double())
    return totals, film, value, path


def pixel_stats(scene, name, n, seed):
    """Image estimate ``(P, 3)`` and the variance of each pixel's estimate ``(P, 3)`` from ``n`` paths."""
    cam = scene.camera
    npix = cam.num_pixels
    _, film, value, path = path_totals(scene, name, n, seed)
    pix = cam.pixel_index(film)
    # Sum the splats of one path in one pixel first: those are the i.i.d. terms.
    key, inv = torch.unique(path * npix + pix, return_inverse=True)
    per = torch.zeros(len(key), 3, dtype=torch.float64).index_add_(0, inv, value.double())
    kp = key % npix
    s1 = torch.zeros(npix, 3, dtype=torch.float64).index_add_(0, kp, per)
    s2 = torch.zeros(npix, 3, dtype=torch.float64).index_add_(0, kp, per * per)
    mean = s1 * npix / n
    var = (s2 * npix * npix / n - mean * mean) / n
    return mean, var.clamp_min(0)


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


def light_variant_scene(kind, res=8, max_depth=4, glass=False, waves=False, bare=False):
    """The Cornell box lit otherwise: ``"area"`` as it is; ``"point"`` a point light under the
    ceiling instead of the area light; ``"sun"`` the box without its ceiling under a sun of 2
    degrees; ``"two_sided"`` the area light lowered to mid-height and emitting from both faces.
    ``glass``: the small box made of glass (specular paths); ``waves``: the green wall's
    shading normals perturbed by normal waves; ``bare``: only the floor (area 4) and the light."""
    import copy

    import yaml
    with open("configs/scenes/cornell_box.yaml") as fh:
        d = copy.deepcopy(yaml.safe_load(fh))
    d["camera"]["resolution"] = [res, res]
    d["render"] = {"max_depth": max_depth, "rr_depth": 100}
    light = next(s for s in d["shapes"] if s.get("name") == "light")
    if kind == "point":
        del light["emission"]
        d["shapes"].remove(light)
        d["lights"] = [{"type": "point", "position": [0.1, 0.7, 0.2], "intensity": [1.5, 1.2, 0.8]}]
    elif kind == "sun":
        d["shapes"] = [s for s in d["shapes"] if s.get("name") not in ("light", "ceiling")]
        d["lights"] = [{"type": "sun", "direction": [-0.3, -1.0, -0.25], "irradiance": [2.0, 1.8, 1.5],
                        "angular_diameter": 2.0}]
    elif kind == "two_sided":
        light["to_world"][0] = {"translate": [0.0, 0.3, 0.01]}
        light["two_sided"] = True
    elif kind != "area":
        raise ValueError(f"kind: expected area, point, sun or two_sided, got {kind!r}")
    if waves:
        d["materials"]["green"]["normal_waves"] = [
            {"amplitude": 0.05, "wavelength": 0.3, "direction": [0.0, 1.0, 0.2], "phase": 0.0},
            {"amplitude": 0.03, "wavelength": 0.17, "direction": [0.0, 0.3, 1.0], "phase": 0.7}]
    if bare:
        d["shapes"] = [s for s in d["shapes"] if s.get("name") in ("floor", "light") and
                       (s.get("name") == "floor" or "emission" in s)]
    if glass:
        d["materials"]["glass"] = {"type": "dielectric", "ior": 1.5}
        next(s for s in d["shapes"] if s.get("name") == "small_box")["material"] = "glass"
    return scene_from_dict(d, name=f"cornell_{kind}")


def film_block_shares(scene, state, weight):
    """Each chain's ``weight`` put in the 2 x 2 block of the film its path's camera-side
    vertex lands in, ``(C, 4)`` (a vertex stored as a direction, prims < 0, is taken from
    the camera)."""
    x1 = state.points[:, 0]
    x1 = torch.where((state.prims[:, 0] < 0)[:, None], scene.camera.position + x1, x1)
    film, vis, _, _, _ = scene.camera.project(x1)
    block = (film[:, 0] * 2).long().clamp(0, 1) + 2 * (film[:, 1] * 2).long().clamp(0, 1)
    out = torch.zeros(len(block), 4, dtype=torch.float64)
    out[torch.arange(len(block)), block] = weight.double() * vis
    return out


def mlt_block_shares(scene, state, cfg, gen, steps=60, extra=None):
    """Run ``steps`` MLT steps from ``state``; per chain, the time-averaged expected share of
    each 2 x 2 film block (current and proposed paths weighted by acceptance), ``(C, 4)``.
    ``extra(path) -> (C,)``: a second per-chain statistic averaged the same way (returned
    second, else ``None``)."""
    from diffusion_course.render.mlt import mlt_step

    share = torch.zeros(cfg.chains, 4, dtype=torch.float64)
    more = torch.zeros(cfg.chains, dtype=torch.float64) if extra is not None else None
    for _ in range(steps):
        old = state
        state, prop, info = mlt_step(scene, state, cfg, gen)
        a = info["accept_prob"]
        share += film_block_shares(scene, old, 1 - a) + film_block_shares(scene, prop, a)
        if extra is not None:
            more += (1 - a) * extra(old) + a * extra(prop)
    return share / steps, (None if more is None else more / steps)


def bdpt_block_shares(scene, spp, seed):
    """The share of the image's luminance in each 2 x 2 film block from one BDPT render
    (the resolution a multiple of 2 on each side), ``(4,)``."""
    from diffusion_course.render import render

    img = render(scene, "bdpt", spp=spp, seed=seed, workers=1).image.double()
    lum = img @ torch.tensor([0.2126, 0.7152, 0.0722], dtype=img.dtype)
    h, w = lum.shape
    r = lum.reshape(2, h // 2, 2, w // 2).sum((1, 3)).reshape(4)
    return r / r.sum()

"""A small physically based renderer in torch: light paths as functions of primary samples.

Layers, bottom up (PBRT's, typed like Mitsuba's):

* ``sampling`` (warps and densities), ``geometry`` (ray-primitive intersection) and
  ``bvh`` (its acceleration structure for meshes), ``microfacet`` + ``materials`` (BSDFs
  with ``sample/eval/pdf``), ``lights`` (area, point, sun: ``sample_li/pdf_li``),
  ``camera`` (pinhole);
* ``scene`` (the compiled scene and its :class:`Features`), ``loader`` (scene files),
  ``mitsuba_xml`` (Mitsuba 3 scene files) and ``meshio`` (OBJ and PLY meshes);
* ``path_space`` (f(x), per-technique area densities, MIS weights: the theory, explicit);
* ``pathtracer``, ``lighttracer`` and ``bdpt`` (wavefront integrators ``u -> (film, value)``),
  ``mlt`` and ``mlt_mutations`` (path-space Metropolis light transport: chains of paths),
  ``film`` (the integrator registry and the film), ``waves`` (one wave of primary
  samples, and the workers rendering several at once), ``render`` (progressive loop with
  error against time), ``imageio`` and ``cli`` (``dcourse render``);
* ``pss`` (the primary-sample-space target log c(u) and Kelemen's mutation),
  ``pss_kernels`` (the sampler core's MH, MALA and HMC kernels as schedules, and
  their settings) and ``pssmlt`` (the Markov-chain loop: bootstrap, chains,
  expected-value splats, diagnostics), behind the ``pssmlt``, ``mala_pss`` and
  ``hmc_pss`` integrators.
"""

from .bdpt import BDPTOptions, bdpt_dimension, bdpt_trace
from .camera import PinholeCamera
from .film import INTEGRATORS, get_integrator, relative_mse
from .lighttracer import light_dimension, light_trace
from .loader import load_scene, scene_from_dict
from .mlt import MLTOptions, mlt_render
from .mis import mis_weights
from .mmlt import MMLTOptions
from .options import IntegratorOptions
from .path_space import Path, measurement_contribution, path_mis_weights, technique_pdfs
from .pathtracer import path_dimension, path_trace
from .pss import KelemenMutation, PSSTarget
from .pss_kernels import MCMCOptions
from .render import RenderResult, render
from .scene import Features, Scene

__all__ = [
    "bdpt_trace", "bdpt_dimension", "MLTOptions", "mlt_render", "PinholeCamera", "INTEGRATORS", "get_integrator", "relative_mse", "light_trace",
    "light_dimension", "load_scene", "scene_from_dict", "mis_weights", "Path",
    "measurement_contribution", "path_mis_weights", "technique_pdfs", "path_trace",
    "path_dimension", "RenderResult", "render", "Features", "Scene", "PSSTarget",
    "KelemenMutation", "MCMCOptions", "MMLTOptions", "BDPTOptions", "IntegratorOptions",
]

"""The report's chapters, in the course's order: one line each.

A chapter names its segment as ``"module:function"`` inside
``diffusion_course.demo``; the function takes a ``Context`` and returns a
``ChapterResult`` (``results.py``). A chapter whose module is not part of this
build shows as such on the page.

``module`` and ``test`` are paths in the repository; ``exercise`` is the name
given to ``dcourse exercise start NAME`` (``None``: no exercise for it yet).
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["Chapter", "CHAPTERS", "PARTS", "chapter"]


@dataclass(frozen=True)
class Chapter:
    name: str
    part: str
    section: str
    title: str
    segment: str
    module: str
    test: str
    exercise: str | None = None


PARTS = ("Theory", "Rendering", "Optimization", "Generative models")

_S, _R, _O, _G = PARTS
CHAPTERS: list[Chapter] = [
    Chapter("markov_chains", _S, "2", "Markov chains", "theory:markov_chains", "diffusion_course/samplers/langevin.py", "tests/test_samplers_kernels.py", "mh"),
    Chapter("sdes", _S, "2.1", "Stochastic differential equations", "theory:sdes", "diffusion_course/samplers/integrators.py", "tests/test_samplers_integrators.py", "brownian"),
    Chapter("brownian", _S, "2.1.1", "Brownian motion", "theory:brownian", "diffusion_course/samplers/integrators.py", "tests/test_samplers_integrators.py", "brownian"),
    Chapter("langevin", _S, "2.1.2", "Langevin dynamics", "theory:langevin", "diffusion_course/samplers/rules.py", "tests/test_samplers_rules.py", "langevin"),
    Chapter("hamiltonian", _S, "2.1.3", "Hamiltonian dynamics", "theory:hamiltonian", "diffusion_course/samplers/integrators.py", "tests/test_samplers_integrators.py", "hmc"),
    Chapter("monte_carlo", _S, "2.2", "Monte Carlo integration", "theory:monte_carlo", "diffusion_course/metrics.py", "tests/test_metrics.py", "mc"),
    Chapter("mh", _S, "2.3.1", "Metropolis-Hastings", "mcmc:mh", "diffusion_course/samplers/mh.py", "tests/test_samplers_kernels.py", "mh"),
    Chapter("lmc", _S, "2.3.2", "Langevin Monte Carlo", "mcmc:lmc", "diffusion_course/samplers/langevin.py", "tests/test_samplers_kernels.py", "langevin"),
    Chapter("annealed_lmc", _S, "2.3.3", "Annealed Langevin Monte Carlo", "mcmc:annealed_lmc", "diffusion_course/samplers/langevin.py", "tests/test_samplers_kernels.py", "annealed"),
    Chapter("hmc", _S, "2.3.4", "Hamiltonian Monte Carlo", "mcmc:hmc", "diffusion_course/samplers/hmc.py", "tests/test_samplers_kernels.py", "hmc"),
    Chapter("table1", _S, "2.3.5", "MH, LMC and HMC compared (Table 1, measured)", "table1_report:chapter", "diffusion_course/samplers/diagnostics.py", "tests/test_diagnostics.py", None),
    Chapter("path_space", _R, "3.1", "Path space", "rendering:path_space", "diffusion_course/render/path_space.py", "tests/test_render_path_space.py", "pathtrace"),
    Chapter("mis", _R, "3.2", "Multiple importance sampling", "rendering:mis", "diffusion_course/render/mis.py", "tests/test_render_integrators.py", "pathtrace"),
    Chapter("path_limits", _R, "3.3", "Limits of Monte Carlo path sampling", "rendering:path_limits", "diffusion_course/render/film.py", "tests/test_render_integrators.py", None),
    Chapter("mlt", _R, "3.4", "Metropolis light transport", "rendering_mlt:mlt", "diffusion_course/render/mlt_mutations.py", "tests/test_render_mlt.py", "pssmlt"),
    Chapter("sgd", _O, "4.2", "Stochastic gradient descent", "optimization:sgd", "diffusion_course/bayes/wells.py", "tests/test_bayes_problems.py", "sgld"),
    Chapter("sgld", _O, "4.3", "Stochastic gradient Langevin dynamics", "optimization:sgld", "diffusion_course/optim/sgld.py", "tests/test_optim_rules.py", "sgld"),
    Chapter("bayes_sgd", _O, "4.4", "Bayesian inference with SGD", "optimization:bayes_sgd", "diffusion_course/bayes/linreg.py", "tests/test_bayes_linreg.py", "sgld"),
    Chapter("vae", _G, "5.1.2", "Variational autoencoders", "vae:vae", "diffusion_course/models/vae.py", "tests/test_vae_bounds.py", "vae"),
    Chapter("hvae", _G, "5.1.3", "Hierarchical VAEs", "vae:hvae", "diffusion_course/models/hvae.py", "tests/test_vae_hvae.py", "vae"),
    Chapter("diffusion", _G, "5.1.4", "Variational diffusion models", "diffusion:chapter", "diffusion_course/models/diffusion/sampling.py", "tests/test_diffusion_samplers.py", "ddpm"),
    Chapter("ebm", _G, "5.2", "Energy-based models", "ebm:chapter", "diffusion_course/models/ebm.py", "tests/test_ebm_train.py", "ebm"),
    Chapter("score", _G, "5.3", "Score-based generative models", "score:chapter", "diffusion_course/models/score", "tests/test_score_samplers.py", "score"),
]


def chapter(name: str) -> Chapter:
    """The chapter called ``name``; ``ValueError`` listing the names otherwise."""
    for c in CHAPTERS:
        if c.name == name:
            return c
    raise ValueError(f"chapter: expected one of {[c.name for c in CHAPTERS]}, got {name!r}")

"""diffusion_course: MCMC across rendering, optimization and generative modeling."""
__version__ = "0.1.0"

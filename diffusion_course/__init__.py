"""diffusion_course: MCMC across rendering, optimization and generative modeling."""
__version__ = "0.1.0"

# A student's exercise workspace, when one is active, shadows library modules
# (diffusion_course/exercises/overlay.py); a no-op otherwise.
from .exercises.overlay import install as _install_exercise_overlay  # noqa: E402

_install_exercise_overlay()

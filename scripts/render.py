"""Render a scene file: ``python scripts/render.py --scene FILE --integrator NAME --spp N``.

A thin entry point for :func:`diffusion_course.render.cli.main` (also ``dcourse render``).
"""

import sys

from diffusion_course.render.cli import main

if __name__ == "__main__":
    sys.exit(main())

"""Render a scene file: ``python scripts/render.py --scene FILE --integrator NAME --spp N``.

A thin entry point for ``dcourse render`` (:mod:`diffusion_course.render.cli`),
with the command line's one error style and exit codes.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from diffusion_course.cli import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main(["render", *sys.argv[1:]]))

"""Step-by-step exercises: list, start, check (see ``diffusion_course.exercises.cli``)."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from diffusion_course.exercises.cli import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())

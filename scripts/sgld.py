"""Run one SGLD worked problem from its config (see ``diffusion_course.bayes.cli``).

    python scripts/sgld.py --config configs/sgld_mixture.yaml [--out runs/sgld] [--set key=value ...]
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from diffusion_course.bayes.cli import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())

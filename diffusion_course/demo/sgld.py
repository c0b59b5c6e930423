"""Demo segment: SGLD finds both modes of Welling & Teh's mixture posterior, and escapes the
shallow well of a double-well loss where SGD stays (a short version of the worked problems)."""

from __future__ import annotations

from pathlib import Path

from ..bayes import mixture, wells


def run(out_dir: Path) -> list[str]:
    """Write the two figures and their JSON under ``out_dir``; one line per file."""
    out_dir = Path(out_dir)
    mix = mixture.run(mixture.MixtureConfig(chains=100, num_steps=2000, burn_in=200), out_dir)
    well = wells.run(wells.WellsConfig(chains=200, num_steps=1500), out_dir)
    sgld = [v for k, v in well["runs"].items() if k != "SGD"][0]
    return [
        f"{out_dir / 'mixture_posterior.png'}: exact posterior vs SGLD histogram "
        f"(mode-A mass {mix['sgld_mode_a_mass']:.2f}, exact {mix['exact_mode_a_mass']:.2f})",
        f"{out_dir / 'mixture_tv.png'}: total variation vs time (final {mix['final_tv']:.2f})",
        f"{out_dir / 'mixture.json'}: the mixture run's numbers",
        f"{out_dir / 'wells.png'}: deep-well occupancy, SGD "
        f"{well['runs']['SGD']['final_deep_fraction']:.2f} vs SGLD "
        f"{sgld['final_deep_fraction']:.2f} (exact {well['exact_deep_mass']:.2f})",
        f"{out_dir / 'wells.json'}: the double-well run's numbers",
    ]


__all__ = ["run"]
